"""No traceback, ever, on any input: a mutation fuzzer over every CLI command that reads files.

The corpus is generated deterministically (one seeded ``random.Random``) from the
repository's own files: the example experiments, the corpus robots and a small gait
file. Each mutant is a byte flip, a truncation, deep nesting, non-UTF-8 bytes, a
huge, negative or non-finite number, a value of the wrong type, an unknown or a
duplicate key, an empty file or a path that does not exist; a few hand-written
cases pin defects found by earlier fuzz runs (an unbounded duration, a robot without
legs, a stream open to every interface...).

For every case and command: the exit status is 0 or 2 (2 when the case is known to
be invalid), a failure prints exactly one line on stderr, and no output holds a
traceback. Commands run in-process through typer's ``CliRunner``; a few run as real
processes to check stderr and the exit status end to end.
"""

from __future__ import annotations

import os
import random
import re
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from components import corpus
from services import actors
from services.cli.app import app

ROOT = Path(__file__).resolve().parents[2]
# paper.toml and paper_quadrupeds.toml are corpus_walk.toml's sections with more robots,
# tasks and variants: their mutants test nothing corpus_walk's do not, and each valid one
# would self-check 132 (30) runs, 3 min (40 s) on 2 cores.
EXPERIMENTS = sorted(p for p in (ROOT / "experiments").glob("*.toml")
                     if not p.name.startswith("paper"))
ROBOTS = sorted((ROOT / "components" / "robots").glob("r*.toml"))
GAIT = b"""# a gait file for r01 (legbots evaluate --gait)
[gait]
freq = 1.0
z = 60.0
dx = 40.0
lH = 25.0
p2 = 0.5
"""
SEED = 11
runner = CliRunner()

Mutator = Callable[[random.Random, bytes], bytes]

_NUMBER = re.compile(rb"(?<=[=\[,{ ])\s*-?\d+(\.\d+)?([eE][-+]?\d+)?(?=\s*[\],}\n#])")
_ASSIGN = re.compile(rb"^[ \t]*[A-Za-z0-9_\"'.-]+[ \t]*=.*$", re.M)
_HEADER = re.compile(rb"^\[[^\n]*\]\s*$", re.M)
BAD_NUMBERS = [b"1e9", b"1e300", b"-1e300", b"-5", b"nan", b"inf", b"-inf", b"0", b"-0.0",
               b"1e-300", b"99999999999999999999999999"]
WRONG_VALUES = [b'"text"', b"[1, 2]", b"{ a = 1 }", b"true", b"1979-05-27T07:32:00Z", b"[]",
                b'""', b"[[1], [2]]"]


def _flip(rng: random.Random, data: bytes) -> bytes:
    if not data:
        return b"\x80"
    i = rng.randrange(len(data))
    return data[:i] + bytes([data[i] ^ (1 << rng.randrange(8))]) + data[i + 1:]


def _truncate(rng: random.Random, data: bytes) -> bytes:
    return data[:rng.randrange(max(1, len(data)))]


def _deep(rng: random.Random, data: bytes) -> bytes:
    n = rng.choice([40, 300, 3000])
    kind = rng.randrange(3)
    if kind == 0:
        value = b"[" * n + b"1" + b"]" * n
    elif kind == 1:
        value = b"{ a = " * n + b"1" + b" }" * n
    else:
        return data + b"\n[" + b".".join([b"deep"] * n) + b"]\nx = 1\n"
    return b"deep = " + value + b"\n" + data


def _non_utf8(rng: random.Random, data: bytes) -> bytes:
    i = rng.randrange(len(data) + 1)
    return data[:i] + rng.choice([b"\xff\xfe", b"\xe9", b"\xc3(", b"\x80\x81"]) + data[i:]


def _number(rng: random.Random, data: bytes) -> bytes:
    spots = list(_NUMBER.finditer(data))
    if not spots:
        return data + b"\nnumber = " + rng.choice(BAD_NUMBERS) + b"\n"
    m = rng.choice(spots)
    return data[:m.start()] + b" " + rng.choice(BAD_NUMBERS) + data[m.end():]


def _wrong_type(rng: random.Random, data: bytes) -> bytes:
    lines = list(_ASSIGN.finditer(data))
    if not lines:
        return data + b"\nkey = " + rng.choice(WRONG_VALUES) + b"\n"
    m = rng.choice(lines)
    key = m.group().split(b"=", 1)[0]
    return data[:m.start()] + key + b"= " + rng.choice(WRONG_VALUES) + data[m.end():]


def _unknown_key(rng: random.Random, data: bytes) -> bytes:
    headers = [0, *(m.end() for m in _HEADER.finditer(data))]
    i = rng.choice(headers)
    return data[:i] + b"\nbogus_key = 1\n" + data[i:]


def _duplicate(rng: random.Random, data: bytes) -> bytes:
    lines = list(_ASSIGN.finditer(data))
    if not lines:
        return data + data
    m = rng.choice(lines)
    return data[:m.end()] + b"\n" + m.group() + data[m.end():]


def _empty(rng: random.Random, data: bytes) -> bytes:
    del rng, data
    return b""


MUTATORS: tuple[Mutator, ...] = (_flip, _truncate, _deep, _non_utf8, _number, _number,
                                 _wrong_type, _wrong_type, _unknown_key, _duplicate)


@dataclass(frozen=True)
class Case:
    """One input file: ``data`` None means the path does not exist."""

    name: str
    data: bytes | None
    invalid: bool = False  # known to be invalid: the command must exit with status 2


def _mutants(rng: random.Random, base: Path | str, data: bytes, n: int) -> Iterator[Case]:
    label = base.name if isinstance(base, Path) else base
    for k in range(n):
        mutate = MUTATORS[k % len(MUTATORS)] if k < len(MUTATORS) else rng.choice(MUTATORS)
        yield Case(f"{label}~{k}:{mutate.__name__.strip('_')}", mutate(rng, data))


def _no_legs(robot: bytes) -> bytes:
    """The robot with its leg chains cut off (the body alone)."""
    return robot.split(b"[[chain]]")[0]


def experiment_cases() -> list[Case]:
    rng = random.Random(SEED)
    out = [Case("empty", b"", True), Case("missing", None, True)]
    for path in EXPERIMENTS:
        out += _mutants(rng, path, path.read_bytes(), 20)
    base = (ROOT / "experiments" / "walk.toml").read_bytes()
    for value in (b"1e9", b"1e300", b"601", b"nan", b"inf", b"-1", b"0"):
        out.append(Case(f"duration={value.decode()}",
                        base.replace(b"duration_s = 6.0", b"duration_s = " + value), True))
    out += [
        Case("endpoint-any", base + b'\n[streaming]\nendpoint = "tcp/0.0.0.0:7447"\n', True),
        Case("endpoint-lan", base + b'\n[streaming]\nendpoint = "tcp/192.168.1.5:7447"\n', True),
        Case("store-root-empty", base + b'\n[store]\nroot = ""\n', True),
        Case("store-root-blank", base + b'\n[store]\nroot = "  "\n', True),
        Case("deep-array", b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n" + base, True),
        Case("deep-inline", b"x = " + b"{a=" * 2000 + b"1" + b"}" * 2000 + b"\n" + base, True),
        Case("deep-fixed", base.replace(b"[robot]", b"[robot]\nfixed = " + b"{a=" * 100 + b"1"
                                        + b"}" * 100), True),
        Case("non-utf8", base + b"\n# caf\xe9\n", True),
        Case("robot-missing", base.replace(b'id = "r01"', b'path = "no/such/robot.toml"'), True),
        Case("robot-unknown", base.replace(b'id = "r01"', b'id = "r99"'), True),
        Case("duplicate-section", base + b"\n[task]\nname = \"walk\"\n", True),
    ]
    return out


def robot_cases() -> list[Case]:
    rng = random.Random(SEED + 1)
    out = [Case("empty", b"", True), Case("missing", None, True)]
    for path in ROBOTS:
        out += _mutants(rng, path, path.read_bytes(), 7)
    r01 = (ROOT / "components" / "robots" / "r01.toml").read_bytes()
    out += [
        Case("no-legs", _no_legs(r01), True),
        Case("non-utf8", r01.replace(b"quadruped", b"quadrup\xe8de"), True),
        Case("deep-array", r01 + b"\n[params.DEEP]\nx = " + b"[" * 5000 + b"]" * 5000, True),
        Case("deep-params", r01.replace(b"[params]", b"[params]\nX = " + b"{a=" * 200 + b"1"
                                        + b"}" * 200), True),
        Case("nan-default", r01.replace(b"default = 20", b"default = nan", 1), True),
        Case("huge-range", r01.replace(b"max = 100", b"max = 1e300", 1), True),
    ]
    return out


def gait_cases() -> list[Case]:
    rng = random.Random(SEED + 2)
    out = [Case("missing", None, True)]
    out += _mutants(rng, "gait.toml", GAIT, 36)
    out += [Case(f"gait-{v.decode()}", GAIT.replace(b"freq = 1.0", b"freq = " + v), True)
            for v in (b"nan", b"inf", b"1e300", b"-5")]
    out += [Case("gait-non-utf8", GAIT + b"# \xff\n", True),
            Case("gait-deep", GAIT + b"x = " + b"[" * 5000 + b"]" * 5000, True),
            Case("gait-unknown", GAIT + b"bogus = 1.0\n", True)]
    return out


def _write(tmp: Path, case: Case, suffix: str = ".toml") -> Path:
    path = tmp / f"{re.sub(r'[^A-Za-z0-9._-]', '_', case.name)}{suffix}"
    if case.data is not None:
        path.write_bytes(case.data)
    return path


@dataclass
class Report:
    """Failures of one command over its cases (asserted empty at the end)."""

    command: str
    runs: int = 0
    failures: list[str] | None = None

    def check(self, case: Case, args: list[str], must_fail: bool = False,
              statuses: tuple[int, ...] = (0, 2)) -> tuple[int, str]:
        """Run ``legbots ARGS`` in-process; record what breaks the contract (``statuses``:
        the exit statuses the command may give; 2 is always bad input)."""
        self.runs += 1
        res = runner.invoke(app, args)
        problems = []
        text = res.output + (res.stderr or "")
        if res.exit_code not in statuses:
            problems.append(f"exit status {res.exit_code}")
        if res.exception is not None and not isinstance(res.exception, SystemExit):
            problems.append(f"{type(res.exception).__name__}: {res.exception}"[:200])
        if "Traceback" in text:
            problems.append("a traceback in the output")
        if (case.invalid or must_fail) and res.exit_code != 2:
            problems.append(f"exit status {res.exit_code} for an invalid input")
        lines = res.stderr.splitlines()
        if res.exit_code == 2 and (len(lines) != 1 or not lines[0].startswith("error: ")):
            problems.append(f"{len(lines)} stderr lines, expected one 'error: ...': "
                            f"{res.stderr[:200]!r}")
        if problems:
            self.failures = [*(self.failures or []), f"{self.command} {case.name}: "
                                                     f"{'; '.join(problems)}"]
        return res.exit_code, res.stderr

    def assert_clean(self) -> None:
        failures = self.failures or []
        assert not failures, (f"{len(failures)} of {self.runs} runs of `{self.command}` broke "
                              "the contract:\n" + "\n".join(failures))


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temporary store for every command (never the user's)."""
    root = tmp_path / "store"
    monkeypatch.setenv("LEGBOTS_STORE", str(root))
    monkeypatch.delenv("LEGBOTS_ZENOH_OPEN", raising=False)
    monkeypatch.delenv("LEGBOTS_MAX_DURATION_S", raising=False)
    return root


@pytest.fixture(scope="module")
def compiled_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One store shared by the evaluate cases: r01 is compiled once."""
    return tmp_path_factory.mktemp("evaluate-store")


def test_validate_and_submit_reject_every_bad_experiment_with_one_line(
        tmp_path: Path, store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def no_ray(*args: object, **kwargs: object) -> None:
        raise AssertionError("submit started Ray for an input that validate rejects")

    monkeypatch.setattr(actors, "connect", no_ray)
    validate, submit = Report("validate"), Report("submit")
    for k, case in enumerate(experiment_cases()):
        path = _write(tmp_path, case)
        # every 8th with validate's self-check (a compile at the defaults, the slow part,
        # tested in test_cli_validate.py): the fuzz is for the reader
        fast = [] if k % 8 == 0 else ["--no-self-check"]
        code, err = validate.check(case, ["validate", str(path), *fast])
        if code == 2 and (case.invalid or k % 2):  # submit refuses it the same way, before Ray
            _, submit_err = submit.check(case, ["submit", str(path), "--store", str(store),
                                                "--quiet"], must_fail=True)
            if submit_err != err:
                submit.failures = [*(submit.failures or []), f"submit {case.name}: says "
                                   f"{submit_err!r}, validate says {err!r}"]
    assert validate.runs > 130
    validate.assert_clean()
    submit.assert_clean()


_LOADS: dict[bytes, bool] = {}


def _loads(path: Path, case: Case) -> bool:
    """Whether the robot loader accepts the file (whatever it raises otherwise)."""
    if case.data is None:
        return False
    if case.data not in _LOADS:
        try:
            corpus.load(path)
            _LOADS[case.data] = True
        except Exception:  # the commands under test say what it was
            _LOADS[case.data] = False
    return _LOADS[case.data]


FULL_SHOWS = 2
"""Accepted mutants compiled in full by `corpus show`/`check` (compiling is the slow part)."""


def _robot_files(report: Report, tmp_path: Path, command: list[str], extra: list[str],
                 statuses: tuple[int, ...] = (0, 2)) -> None:
    """``legbots COMMAND FILE EXTRA`` over every robot mutant the loader rejects, and the
    first few it accepts (with every known-invalid one)."""
    accepted = 0
    for case in robot_cases():
        path = _write(tmp_path, case)
        if _loads(path, case):
            accepted += 1
            if accepted > FULL_SHOWS and not case.invalid:
                continue
        report.check(case, [*command, str(path), *extra], statuses=statuses)


def test_corpus_show_rejects_every_bad_robot_with_one_line(tmp_path: Path, store: Path) -> None:
    show = Report("corpus show")
    _robot_files(show, tmp_path, ["corpus", "show"], ["--pitch", "6"])
    for args in (["--pitch", "nan"], ["--pitch", "0"], ["--pitch", "-1"], ["--pitch", "inf"],
                 ["--pitch", "1e-9"], ["--set", "BODY=nan"], ["--set", "BODY=inf"],
                 ["--set", "BODY=1e300"]):
        show.check(Case(" ".join(args), b"", True), ["corpus", "show", "r01", *args])
    assert show.runs > 100
    show.assert_clean()


def test_corpus_check_rejects_every_bad_robot_with_one_line(tmp_path: Path, store: Path) -> None:
    """`corpus check` exits 1 when links interpenetrate (a finding, not bad input)."""
    check = Report("corpus check")
    _robot_files(check, tmp_path, ["corpus", "check"], [], statuses=(0, 1, 2))
    for args in (["--set", "BODY=nan"], ["--set", "BODY=inf"], ["--set", "BODY=1e300"],
                 ["--set", "NOPE=3"], ["--set", "BODY"]):
        check.check(Case(" ".join(args), b"", True), ["corpus", "check", "r01", *args])
    check.check(Case("missing file", None, True), ["corpus", "check", str(tmp_path / "no.toml")])
    assert check.runs > 100
    check.assert_clean()


def test_evaluate_rejects_every_bad_robot_gait_and_option_with_one_line(
        tmp_path: Path, compiled_store: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LEGBOTS_STORE", str(compiled_store))
    monkeypatch.delenv("LEGBOTS_MAX_DURATION_S", raising=False)
    evaluate = Report("evaluate")
    quick = ["--duration", "0.05", "--no-backlash"]
    for case in gait_cases():
        evaluate.check(case, ["evaluate", "r01", "--gait", str(_write(tmp_path, case)), *quick])
    for k, case in enumerate(robot_cases()):  # half the loader's refusals (a valid mutant
        path = _write(tmp_path, case)          # would compile: slow) and every known case
        if case.invalid or (k % 2 == 0 and not _loads(path, case)):
            evaluate.check(case, ["evaluate", str(path), *quick])
    bad_options = [["--seed", "-5"], ["--seed", str(2**70)], ["--duration", "1e9"],
                   ["--duration", "1e300"], ["--duration", "nan"], ["--duration", "inf"],
                   ["--duration", "-1"], ["--duration", "0"], ["--task", "fly"],
                   ["--seed", "abc"], ["--duration", "soon"], ["--bogus-option"],
                   ["--set", "L1=nan"], ["--set", "L1=inf"], ["--set", "nope=1"],
                   ["--gait-set", "freq=nan"], ["--gait-set", "freq=-inf"],
                   ["--gait-set", "bogus=1"], ["--gait", str(tmp_path)],
                   ["--record", "/proc/nope/x.zarr"], ["--record", str(ROBOTS[0])],
                   ["--store", ""]]
    for args in bad_options:
        evaluate.check(Case(" ".join(args), b"", True), ["evaluate", "r01", *quick, *args])
    record = tmp_path / "new" / "dir" / "run.zarr"
    evaluate.check(Case("--record in a new directory", b""),
                   ["evaluate", "r01", *quick, "--record", str(record)])
    assert record.is_dir()
    assert evaluate.runs > 100
    evaluate.assert_clean()


MISSING = "does-not-exist"


@pytest.mark.parametrize("args", [
    ["store", "verify"], ["store", "info"], ["store", "ls"], ["store", "gc", "--dry-run"],
    ["store", "show", "0" * 64], ["runs"], ["status", "some-run"], ["best", "some-run"],
])
def test_reading_a_store_that_does_not_exist_is_an_error(tmp_path: Path, store: Path,
                                                         args: list[str]) -> None:
    report = Report(" ".join(args))
    report.check(Case("missing store", None, True), [*args, "--store", str(tmp_path / MISSING)])
    report.assert_clean()
    assert not (tmp_path / MISSING).exists()


def _legbots(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", "from services.cli.app import main; main()",
                           *args], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300,
                          check=False)


def test_real_processes_print_one_error_line_and_exit_2(tmp_path: Path) -> None:
    env = {**os.environ, "LEGBOTS_STORE": str(tmp_path / "store"), "COLUMNS": "40",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    env.pop("LEGBOTS_MAX_DURATION_S", None)
    deep = tmp_path / "deep.toml"
    deep.write_bytes(b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n")
    long_key = tmp_path / ("a-rather-long-file-name-" * 3 + ".toml")
    long_key.write_bytes((ROOT / "experiments" / "walk.toml").read_bytes()
                         + b"\n[streaming]\nendpoint = \"tcp/0.0.0.0:7447\"\n")
    for args in (["validate", str(deep), str(long_key)],
                 ["evaluate", "r01", "--seed", "-5", "--duration", "1e300"]):
        p = _legbots(*args, env=env)
        errors = [ln for ln in p.stderr.splitlines() if "pybullet build time" not in ln]
        assert p.returncode == 2, (args, p.returncode, p.stderr)
        assert "Traceback" not in p.stderr + p.stdout
        files = sum(1 for a in args if a.endswith(".toml"))
        assert len(errors) == max(1, files), errors
        assert all(ln.startswith("error: ") for ln in errors), errors
