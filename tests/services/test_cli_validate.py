"""``legbots validate``: summaries of valid files, exit status 2 and the key for broken ones.

The property tests mutate a valid experiment (drop a key, change a type, add an
unknown key, inject an out-of-range number, garble the TOML) and require that the
CLI never shows a traceback, and that it accepts exactly the mutations that leave a
valid file: each test states which those are (dropping an optional key, a number in
range), and any other must exit 2 with a message naming the mutated key (or, for
garbled text, a key or the TOML syntax error). A broken file accepted fails the test.
"""

from __future__ import annotations

import copy
import json
import math
import re
import shutil
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from components import corpus
from legbots_core.experiment.model import digest, run_id
from legbots_core.experiment.parse import parse_experiment, parse_mapping
from services.cli.app import app

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "experiments").glob("*.toml"))
runner = CliRunner()

BASE_TOML = """\
[experiment]
name = "prop"
seed = 2
description = "the valid experiment that the property tests break"

[robot]
id = "r01"
search = { L1 = [30, 120], L2 = "full", L3 = "full" }

[robot.fixed]
BODY = 40

[task]
name = "walk"
duration_s = 6.0

[gait]
search = ["x", "y", "z", "dx", "p2"]

[gait.fixed]
freq = 1.0

[simulation]
friction = 0.5
dt_s = 0.001
control_hz = 50.0
backlash = true

[simulation.servo]
filter_keep = 0.8

[optimizer]
restarts = 1
popsize = 8
tolfun = 1e-6

[budget]
max_evaluations = 100
max_wall_s = 60.0

[workers]
count = 2

[streaming]
enabled = false
endpoint = "tcp/127.0.0.1:7447"
"""


def run(*args: str | Path, self_check: bool = False) -> tuple[int, str]:
    """validate ARGS; without the self-check (a compile per robot) unless asked."""
    flags = [] if self_check else ["--no-self-check"]
    r = runner.invoke(app, ["validate", *flags, *map(str, args)])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    assert "Traceback" not in r.output
    return r.exit_code, " ".join(r.output.split())


@pytest.fixture(scope="module")
def workdir() -> Iterator[Path]:
    d = Path(tempfile.mkdtemp(prefix="legbots-validate-"))
    yield d
    shutil.rmtree(d)


def test_every_example_is_valid_and_summarized() -> None:
    # The whole-corpus campaigns' 22 robots are self-checked by tests/components/test_corpus.py
    # (~1 s each; paper.toml's 132 runs self-checked take 3 min on 2 cores).
    corpus_wide = ("corpus_walk.toml", "corpus_checkpoints.toml", "paper.toml",
                   "paper_quadrupeds.toml")
    code, out = run(*(p for p in EXAMPLES if p.name not in corpus_wide), self_check=True)
    assert code == 0, out
    assert "warning" not in out
    code, walk = run(*(ROOT / "experiments" / name for name in corpus_wide))
    assert code == 0, walk
    assert "paper.toml: 132 runs, valid" in walk and "paper_quadrupeds.toml: 30 runs, valid" in walk
    assert "paper-r15-checkpoints-lowfreq" in walk and "paper4-r22-walk-energy-free" in walk
    for name, one in (("corpus_walk.toml", "corpus_walk-r22-walk-paper"),
                      ("corpus_checkpoints.toml", "corpus_checkpoints-r22-checkpoints-paper")):
        assert f"{name}: 22 runs, valid" in walk and one in walk
    assert "corpus_campaign.toml: 16 runs, valid" in out
    assert "quickstart (run id quickstart-" in out
    assert "r01 (4 legs)" in out and "d = 16: 4 body (BODY, L1, L2, L3) + 12 gait" in out
    assert "corpus-r04-checkpoints-lowfreq" in out and "r04 (6 legs)" in out


def test_summary_gives_dimension_fixed_values_budget_and_run_id(workdir: Path) -> None:
    f = workdir / "base.toml"
    f.write_text(BASE_TOML)
    code, out = run(f)
    assert code == 0, out
    exp = parse_experiment(BASE_TOML)
    assert f"prop (run id {run_id(exp)})" in out
    assert "d = 8: 3 body (L1, L2, L3) + 5 gait (x, y, z, dx, p2)" in out
    assert "fixed BODY = 40, freq = 1" in out
    assert "budget 100 evaluations, 60 s; BIPOP CMA-ES, 1 restarts, population 8" in out


def test_json_output_gives_the_run_id_digest_and_space(workdir: Path) -> None:
    f = workdir / "json.toml"
    f.write_text(BASE_TOML)
    r = runner.invoke(app, ["validate", "--json", str(f)])
    assert r.exit_code == 0, r.output
    (row,) = json.loads(r.stdout)
    exp = parse_experiment(BASE_TOML)
    assert (row["run_id"], row["digest"]) == (run_id(exp), digest(exp))
    assert (row["legs"], row["dimension"]) == (4, 8)
    assert row["morphology"] == ["L1", "L2", "L3"] and row["gait"] == ["x", "y", "z", "dx", "p2"]
    assert parse_mapping(row["experiment"]) == exp


def test_a_robot_file_relative_to_the_experiment(workdir: Path) -> None:
    sub = workdir / "rel"
    (sub / "robots").mkdir(parents=True)
    shutil.copy(corpus.robot_path("r01"), sub / "robots" / "mine.toml")
    f = sub / "e.toml"
    f.write_text(BASE_TOML.replace('id = "r01"', 'path = "robots/mine.toml"'))
    code, out = run(f)
    assert code == 0, out
    assert "mine.toml (4 legs)" in out


@pytest.mark.parametrize(("old", "new", "message"), [
    ('id = "r01"', 'id = "r99"', "robot.id: 'r99' is neither a corpus robot"),
    ("BODY = 40", "BOD = 40", "robot.fixed.BOD: unknown robot parameter of r01 (did you mean "
     "'BODY'?)"),
    ("BODY = 40", "BODY = 400", "robot.fixed.BODY: 400 is out of range"),
    ('L2 = "full"', "L2 = [10, 100]", "robot.search.L2: [10, 100] is not inside"),
    ('"p2"]', '"p7"]', "gait.search.p7: unknown gait parameter for 4 legs"),
    ("freq = 1.0", "frequency = 1.0", "gait.fixed.frequency: unknown gait parameter"),
    ("tolfun = 1e-6", "tol_fun = 1e-6", "optimizer.tol_fun: unknown key (did you mean "
     "'tolfun'?)"),
    ("max_evaluations = 100\nmax_wall_s = 60.0", "", "budget: empty budget"),
    ("popsize = 8", 'popsize = "8"', "optimizer.popsize: expected an integer, got a string"),
    ("friction = 0.5", "friction = -0.5", "simulation.friction: -0.5 is out of range"),
    ('name = "walk"', 'name = "walk', "invalid TOML"),
])
def test_an_invalid_file_exits_2_with_file_line_and_key(workdir: Path, old: str, new: str,
                                                         message: str) -> None:
    f = workdir / "bad.toml"
    f.write_text(BASE_TOML.replace(old, new))
    code, out = run(f)
    assert code == 2
    assert re.search(rf"error: {re.escape(str(f))}:\d+: ", out), out
    assert message in out


def test_an_unknown_campaign_robot_points_at_its_entry(workdir: Path) -> None:
    f = workdir / "campaign.toml"
    text = (ROOT / "experiments" / "corpus_campaign.toml").read_text().replace('"r09"', '"r99"')
    f.write_text(text)
    code, out = run(f)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("robots ="))
    assert code == 2
    assert f"{f}:{line}: campaign.robots[3]: 'r99' is neither a corpus robot" in out


def test_a_campaign_value_outside_one_robots_box_names_the_run(workdir: Path) -> None:
    f = workdir / "campaign2.toml"
    text = (ROOT / "experiments" / "corpus_campaign.toml").read_text().replace(
        "[experiment]", "[robot.fixed]\nBODY = 30\n\n[experiment]")
    f.write_text(text)
    code, out = run(f)
    assert code == 2
    # BODY 30 fits r01 and r03 ([20, 100]) but not r04 ([40, 100], docs/facts.md)
    assert "robot.fixed.BODY: 30 is out of range" in out and "(in run corpus-r04-walk-paper)" in out


def test_missing_section_and_missing_file(workdir: Path) -> None:
    f = workdir / "nosection.toml"
    f.write_text(BASE_TOML.split("[task]")[0] + "[budget]\nmax_evaluations = 100\n")
    code, out = run(f)
    assert code == 2 and "task: missing section [task]" in out
    code, out = run(workdir / "absent.toml")
    assert code == 2 and "absent.toml: cannot read the file" in out


def test_every_file_is_checked_and_one_bad_file_fails_the_command(workdir: Path) -> None:
    good, bad = workdir / "good.toml", workdir / "bad2.toml"
    good.write_text(BASE_TOML)
    bad.write_text(BASE_TOML.replace("seed = 2", "seed = 0"))
    code, out = run(bad, good)
    assert code == 2
    assert "experiment.seed: 0 is out of range" in out and "good.toml: 1 run, valid" in out


# ---- property tests: broken files never give a traceback ---------------------------------

BASE: dict[str, Any] = tomllib.loads(BASE_TOML)


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(map(toml_value, v)) + "]"
    return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def dumps(doc: dict[str, Any], prefix: str = "") -> str:
    """A small TOML writer: scalars and arrays as values, tables as [headers]."""
    lines = [f"{toml_key(k)} = {toml_value(v)}" for k, v in doc.items()
             if not isinstance(v, dict)]
    text = (f"[{prefix}]\n" if prefix else "") + "".join(line + "\n" for line in lines)
    for k, v in doc.items():
        if isinstance(v, dict):
            text += "\n" + dumps(v, f"{prefix}.{toml_key(k)}" if prefix else toml_key(k))
    return text


def paths(doc: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for k, v in doc.items():
        out.append((*prefix, k))
        if isinstance(v, dict):
            out += paths(v, (*prefix, k))
    return out


def tables(doc: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    return [prefix] + [p for k, v in doc.items() if isinstance(v, dict)
                       for p in tables(v, (*prefix, k))]


def mutated(path: tuple[str, ...], value: Any = None, drop: bool = False) -> dict[str, Any]:
    doc = copy.deepcopy(BASE)
    node = doc
    for k in path[:-1]:
        node = node.setdefault(k, {})
    if drop:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


def check(workdir: Path, text: str, path: tuple[str, ...] | None, valid: bool = False) -> None:
    """Validate ``text``: accepted (exit 0) if ``valid``, else exit 2 naming ``path``.

    ``path`` None is garbled text, whose validity the test cannot know: it may be
    accepted only if it still is TOML."""
    f = workdir / "prop.toml"
    f.write_text(text)
    code, out = run(f)
    assert code in (0, 2), out
    if valid:
        assert code == 0, (path, out)
        return
    if path is None and code == 0:
        tomllib.loads(text)  # accepted garbled text must at least be valid TOML
        return
    assert code == 2, (path, "a broken file was accepted")
    assert out.startswith("error: "), out
    if path is None:  # garbled text: a syntax error or some key
        key_path = r'(?:[^\s"]|"[^"]*")+'  # parts may be quoted: gait.search." x"
        assert "invalid TOML" in out or re.match(rf"error: \S+?(:\d+)?: {key_path}: ", out), out
        return
    names = {".".join(path[:i]) for i in range(1, len(path) + 1)}
    named = re.match(r"error: \S+?(:\d+)?: (\S+): ", out)
    assert named, out
    key = named.group(2)
    assert any(key == n or key.startswith(n + ".") or key.startswith(n + "[")
               for n in names), (path, out)


PROPERTY = settings(max_examples=100, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
ALL_PATHS = paths(BASE)
OTHER_TYPES = st.sampled_from(["text", 3, 2.5, True, [1, "a"], {"k": 1}])
BAD_NUMBERS = st.sampled_from([math.nan, math.inf, -math.inf, -1e30, 1e30, -1.0])
def _leaf(doc: dict[str, Any], path: tuple[str, ...]) -> Any:
    for k in path:
        doc = doc[k]
    return doc


NUMERIC_PATHS = [p for p in ALL_PATHS if isinstance(_leaf(BASE, p), int | float)
                 and not isinstance(_leaf(BASE, p), bool)]
REQUIRED = {("experiment",), ("experiment", "name"), ("robot",), ("robot", "id"), ("task",),
            ("task", "name"), ("budget",)}
"""The keys of BASE a valid experiment cannot do without (every other has a default)."""
UNBOUNDED_ABOVE = {("optimizer", "tolfun"), ("budget", "max_wall_s")}
"""Numbers with no upper limit: 1e30 there is a valid (if useless) value."""


def _other_type(path: tuple[str, ...], value: Any) -> Any:
    """``value``, unless it has the leaf's own type or is an int where a float is (TOML's
    integers are numbers too): then a value no key accepts in that place."""
    leaf = _leaf(BASE, path)
    if type(value) is type(leaf) or (type(value) is int and type(leaf) is float):
        return "text" if isinstance(value, dict | int) else {"k": 1}
    return value


@PROPERTY
@given(path=st.sampled_from(ALL_PATHS))
def test_dropping_a_key_is_an_error_only_for_a_required_one(workdir: Path,
                                                            path: tuple[str, ...]) -> None:
    check(workdir, dumps(mutated(path, drop=True)), path, valid=path not in REQUIRED)


@PROPERTY
@given(path=st.sampled_from(ALL_PATHS), value=OTHER_TYPES)
def test_a_value_of_another_type_is_named(workdir: Path, path: tuple[str, ...],
                                          value: Any) -> None:
    check(workdir, dumps(mutated(path, _other_type(path, value))), path)


@PROPERTY
@given(table=st.sampled_from(tables(BASE)), name=st.from_regex(r"[a-z][a-z_]{0,10}",
                                                                 fullmatch=True))
def test_an_unknown_key_is_named(workdir: Path, table: tuple[str, ...], name: str) -> None:
    name += "_zz"  # no key, robot parameter or gait parameter ends so
    check(workdir, dumps(mutated((*table, name), 1)), (*table, name))


@PROPERTY
@given(path=st.sampled_from(NUMERIC_PATHS), value=BAD_NUMBERS)
def test_an_out_of_range_number_is_named(workdir: Path, path: tuple[str, ...],
                                         value: float) -> None:
    check(workdir, dumps(mutated(path, value)), path,
          valid=value == 1e30 and path in UNBOUNDED_ABOVE)


@PROPERTY
@given(data=st.data())
def test_garbled_toml_never_gives_a_traceback(workdir: Path, data: st.DataObject) -> None:
    text = BASE_TOML
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(text) - 1))
        cut = data.draw(st.integers(0, 3))
        junk = data.draw(st.text(alphabet='[]{}=".,#\n \\abc1-', max_size=3))
        text = text[:i] + junk + text[i + cut:]
    check(workdir, text, None)


def test_the_property_check_fails_when_a_broken_file_is_accepted(workdir: Path) -> None:
    with pytest.raises(AssertionError, match="a broken file was accepted"):
        check(workdir, BASE_TOML, ("experiment", "name"))  # valid, but said to be broken


def test_the_toml_writer_round_trips_the_base() -> None:
    assert tomllib.loads(dumps(BASE)) == BASE


DEEP_TOML = BASE_TOML.replace(
    'search = ["x", "y", "z", "dx", "p2"]', 'search = ["dx", "p2"]').replace(
    "[gait.fixed]\nfreq = 1.0", "[gait.fixed]\nfreq = 1.0\nx = 0.2\ny = 0.2\nz = 0")
"""r01 with its legs folded into each other at the posture."""


def test_a_robot_inside_itself_at_the_defaults_is_an_error_with_pairs_and_depths(
        workdir: Path) -> None:
    f = workdir / "deep.toml"
    f.write_text(DEEP_TOML)
    assert run(f)[0] == 0
    code, out = run(f, self_check=True)
    assert code == 2
    assert re.search(r"deep.toml:\d+: robot.id: at the experiment's defaults r01: \d+ link", out)
    assert re.search(r"\(posture: thigh3 / thigh4 \d+\.\d mm; ", out)
    assert "max_start_overlap_mm = 5 mm" in out and "robot file" in out


def test_the_check_follows_the_experiments_limit(workdir: Path) -> None:
    f = workdir / "off.toml"
    f.write_text(DEEP_TOML.replace(
        "[simulation]\n", "[simulation]\nmax_start_overlap_mm = false\n"))
    code, out = run(f, self_check=True)
    assert code == 0, out
    assert "warning:" in out and "interpenetrate" in out
