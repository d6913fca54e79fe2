"""Robot files: parsing, and every class of error names the file, the key path and the reason."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from legbots_core.robot import RobotFileError, load_robot, parse_robot
from legbots_core.robot.spec import DEFAULT_RANGE_DEG, load_robot_file
from tests.legbots_core.robot.toy import REGISTRY, TOY_ROBOT


def test_chain_is_repeated_on_every_anchor(toy_spec):
    ids = [n.id for n in toy_spec.nodes]
    assert ids[0] == "body"
    assert sorted(ids[1:]) == sorted([f"hip{k}" for k in range(1, 5)]
                                     + [f"foot{k}" for k in range(1, 5)])
    for k in range(1, 5):
        hip, foot = toy_spec.node(f"hip{k}"), toy_spec.node(f"foot{k}")
        assert (hip.parent, hip.parent_anchor, hip.anchor) == ("body", f"leg{k}", "a")
        assert (foot.parent, foot.parent_anchor, foot.anchor) == (f"hip{k}", "b", "a")
        assert hip.range_deg == DEFAULT_RANGE_DEG
        assert foot.range_deg == (-120.0, 30.0)
        assert hip.params == {"Height": "L1", "Angle": 90.0}


def test_parents_come_before_children(toy_spec):
    seen: set[str] = set()
    for n in toy_spec.nodes:
        assert n.parent is None or n.parent in seen
        seen.add(n.id)


def test_resolve_quantizes_and_checks_ranges(toy_spec):
    assert toy_spec.resolve({"L1": 40.4})["L1"] == 40.0
    assert toy_spec.resolve()["BODY"] == 30.0
    with pytest.raises(RobotFileError, match=r"toy.toml: L1: 81 mm is outside its range"):
        toy_spec.resolve({"L1": 81})
    with pytest.raises(RobotFileError, match="unknown robot parameter"):
        toy_spec.resolve({"NOPE": 1})


def test_load_robot_reads_and_validates_a_file(tmp_path: Path):
    path = tmp_path / "toy.toml"
    path.write_text(TOY_ROBOT)
    spec = load_robot(path, REGISTRY)
    assert spec.name == "toy" and len(spec.nodes) == 9 and spec.source == str(path)


def _edit(old: str, new: str) -> str:
    assert old in TOY_ROBOT
    return TOY_ROBOT.replace(old, new, 1)


CYCLE = TOY_ROBOT + """
[[node]]
id = "x"
component = "arm_u"
parent = "y"

[[node]]
id = "y"
component = "arm_u"
parent = "x"
"""

# (robot text, key path, words of the reason); structure errors, then registry errors.
BAD = {
    "unknown top-level key": (TOY_ROBOT + "\ncolour = 'red'\n", "colour", "unknown key"),
    "unknown node key": (_edit('component = "arm_u"', 'component = "arm_u"\nheight = 3'),
                         "chain[0].node[0].height", "unknown key"),
    "default outside range": (_edit("default = 40, min = 25", "default = 20, min = 25"),
                              "params.L1.default", "outside its range"),
    "dangling parameter reference": (_edit('Length = "L2"', 'Length = "L9"'),
                                     "chain[0].node[1].params.Length",
                                     "undefined robot parameter 'L9'"),
    "cycle": (CYCLE, "parent", "cycle in the component tree"),
    "unknown parent": (_edit('parent = "body"', 'parent = "torso"'), "parent",
                       "unknown node 'torso'"),
    "anchor used twice": (_edit('"leg4"]', '"leg3"]'), "chain[0].anchors[3]",
                          "already holds 'hip3'"),
    "bad range": (_edit("range_deg = [-120, 30]", "range_deg = [30, -120]"),
                  "chain[0].node[1].range_deg", "not below"),
    "wrong type": (_edit("min = 20, max = 60", "min = 'low', max = 60"), "params.BODY.min",
                   "expected a finite number"),
}

BAD_REGISTRY = {
    "unknown component": (_edit('component = "toy_foot"', 'component = "toy_fot"'),
                          "chain[0].node[1].component", "unknown component 'toy_fot'"),
    "unknown component parameter": (_edit('Length = "L2"', 'Lenght = "L2"'),
                                    "chain[0].node[1].params.Lenght", "unknown parameter"),
    "unknown anchor": (_edit('component = "toy_foot"', 'component = "toy_foot"\nanchor = "z"'),
                       "chain[0].node[1].anchor", "unknown anchor 'z'"),
    "unknown chain anchor": (_edit('"leg4"]', '"leg9"]'), "chain[0].anchors[3]",
                             "unknown anchor 'leg9'"),
    "two female anchors": (_edit('component = "toy_foot"\nparams = { Length = "L2" }',
                                 'component = "arm_u"'),
                           "chain[0].node[1].anchor", "two female anchors"),
    "two male anchors": (_edit('component = "arm_u"\nparams = { Height = "L1", Angle = 90 }',
                               'component = "toy_foot"\nparams = { Length = 60 }'),
                         "chain[0].node[0].anchor", "two male anchors"),
    "robot range wider than the component's": (_edit("max = 120", "max = 200"),
                                                "chain[0].node[1].params.Length",
                                                "exceeds toy_foot.Length's range"),
}


@pytest.mark.parametrize("case", sorted(BAD) + sorted(BAD_REGISTRY))
def test_bad_robot_file_names_file_key_and_reason(tmp_path: Path, case: str):
    text, key, reason = BAD.get(case) or BAD_REGISTRY[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(RobotFileError) as info:
        load_robot(path, REGISTRY)
    e = info.value
    assert e.source == str(path)
    assert e.key.endswith(key), e.key
    assert reason in e.reason
    assert e.line is not None, "the key's line (or its table's) is found in the text"
    assert str(e) == f"{path}:{e.line}: {e.key}: {e.reason}"
    assert key.rsplit(".", 1)[-1].split("[")[0] in text.splitlines()[e.line - 1] \
        or text.splitlines()[e.line - 1].lstrip().startswith("[")  # the key or its table


@pytest.mark.parametrize("case", sorted(BAD))
def test_structure_errors_need_no_registry(case: str):
    text, _key, reason = BAD[case]
    with pytest.raises(RobotFileError, match=re.escape(reason)):
        parse_robot(tomllib.loads(text), "x.toml")


def test_a_misspelt_key_gets_its_line_and_a_suggestion(tmp_path: Path):
    path = tmp_path / "typo.toml"
    text = TOY_ROBOT.replace('id = "foot"', 'id = "foot"\nrange_dge = [-90, 0]')
    path.write_text(text)
    with pytest.raises(RobotFileError) as e:
        load_robot(path, REGISTRY)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("range_dge"))
    assert e.value.line == line and e.value.key.endswith(".range_dge")
    assert "(did you mean 'range_deg'?)" in e.value.reason


def test_a_second_chains_nodes_are_located_in_that_chain(tmp_path: Path):
    """``[[chain.node]]`` counts from 0 again in every ``[[chain]]``."""
    path = tmp_path / "two.toml"
    text = TOY_ROBOT.replace('anchors = ["leg1", "leg2", "leg3", "leg4"]',
                             'anchors = ["leg1", "leg2"]')
    chain = text[text.index("[[chain]]"):]
    text += "\n" + chain.replace('["leg1", "leg2"]', '["leg3", "leg4"]').replace(
        'component = "toy_foot"', 'component = "toy_fot"').replace('id = "', 'id = "r')
    path.write_text(text)
    with pytest.raises(RobotFileError) as e:
        load_robot(path, REGISTRY)
    lines = text.splitlines()
    assert e.value.key == "chain[1].node[1].component"
    assert lines[e.value.line - 1] == 'component = "toy_fot"'
    assert "(did you mean 'toy_foot'?)" in e.value.reason


def test_toml_syntax_error_and_missing_file(tmp_path: Path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = \n")
    with pytest.raises(RobotFileError, match=r"broken\.toml: invalid TOML"):
        load_robot_file(bad)
    with pytest.raises(RobotFileError, match="cannot read"):
        load_robot_file(tmp_path / "absent.toml")


def test_a_gait_table_gives_the_robots_default_gait():
    spec = parse_robot(tomllib.loads(TOY_ROBOT + "\n[gait]\nz = 70\nfreq = 1.5\n"), "g.toml")
    assert dict(spec.gait) == {"z": 70.0, "freq": 1.5}
    assert dict(parse_robot(tomllib.loads(TOY_ROBOT), "toy.toml").gait) == {}


@pytest.mark.parametrize(("table", "key", "reason"), [
    ("zz = 1", "gait.zz", "unknown"),
    ("z = 400", "gait.z", "is outside [0, 300] mm"),
    ("freq = 'fast'", "gait.freq", "expected a finite number"),
])
def test_a_bad_gait_table_names_file_and_key(table: str, key: str, reason: str):
    with pytest.raises(RobotFileError) as e:
        parse_robot(tomllib.loads(TOY_ROBOT + f"\n[gait]\n{table}\n"), "g.toml")
    assert e.value.source == "g.toml" and e.value.key == key
    assert reason in str(e.value)


def test_a_gait_phase_for_a_missing_leg_is_an_error(tmp_path: Path):
    path = tmp_path / "g.toml"
    path.write_text(TOY_ROBOT + "\n[gait]\np9 = 0.5\n")
    with pytest.raises(RobotFileError) as e:
        load_robot(path, REGISTRY)
    assert e.value.key == "gait.p9"
