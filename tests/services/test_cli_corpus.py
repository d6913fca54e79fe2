"""`legbots corpus list|show|export`: output, files written, and user errors (exit 2)."""

from __future__ import annotations

import csv
from pathlib import Path

import pybullet as p
import pytest
import trimesh
from typer.testing import CliRunner

from components import corpus
from services.cli.app import app

runner = CliRunner()
ROBOT = "r01"


def run(*args: str) -> tuple[int, str, object]:
    r = runner.invoke(app, list(args))
    return r.exit_code, " ".join(r.output.split()), r.exception


def test_list_shows_every_robot_with_legs_motors_and_ranges() -> None:
    code, out, _ = run("corpus", "list")
    assert code == 0
    for rid in corpus.ids():
        assert rid in out
    assert "BODY=20 [20..100] mm" in out


def test_show_prints_tree_masses_legs_and_ranges() -> None:
    code, out, _ = run("corpus", "show", ROBOT, "--set", "L1=60", "--pitch", "2")
    assert code == 0, out
    assert "L1 │ 60" in out or "L1 60" in out
    assert "hip1" in out and "shin4" in out and "total mass" in out
    assert "12 motors, 4 legs" in out
    assert "-3.142" in out  # the knee range [-π, 0]


def test_show_accepts_a_robot_file_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(corpus.robot_path(ROBOT).read_text())
    code, out, _ = run("corpus", "show", str(path), "--pitch", "3")
    assert code == 0 and "12 motors" in out


def test_export_writes_parts_bom_mesh_and_urdf(tmp_path: Path) -> None:
    out_dir = tmp_path / "out"
    code, out, _ = run("corpus", "export", ROBOT, "--out", str(out_dir), "--pitch", "3")
    assert code == 0, out
    with (out_dir / "bom.csv").open() as f:
        rows = list(csv.DictReader(f))
    servos = [r for r in rows if r["item"] == "Robotis XL-320"]
    assert len(servos) == 1 and servos[0]["count"] == "12"
    parts = [r for r in rows if r["kind"] == "part"]
    assert parts and all((out_dir / "parts" / r["file"]).is_file() for r in parts)
    assert sum(int(r["count"]) for r in parts) >= 4 * 3
    whole = trimesh.load(out_dir / f"{ROBOT}.stl")
    assert whole.faces.shape[0] > 1000
    urdf = out_dir / "urdf" / f"{ROBOT}.urdf"
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(urdf), flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        assert p.getNumJoints(body, physicsClientId=cid) == 12
    finally:
        p.disconnect(cid)


BAD_EDITS = {
    "unknown component": ('component = "double_u"', 'component = "double_uu"',
                          "chain[0].node[0].component", "unknown component"),
    "two male anchors": ('component = "double_u"\nparams = { Height = "L1" }',
                         'component = "side_to_side"', "chain[0].node[0].anchor",
                         "two male anchors"),
    "dangling reference": ('Size = "L2"', 'Size = "L7"', "chain[0].node[1].params.Size",
                           "undefined robot parameter"),
    "default outside range": ("default = 45, min = 30", "default = 25, min = 30",
                              "params.L1.default", "outside its range"),
    "unknown key": ('doc = "', 'colour = 1\ndoc = "', "colour", "unknown key"),
}


@pytest.mark.parametrize("case", sorted(BAD_EDITS))
def test_a_bad_robot_file_exits_2_naming_file_key_and_reason(tmp_path: Path, case: str) -> None:
    old, new, key, reason = BAD_EDITS[case]
    text = corpus.robot_path(ROBOT).read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    code, out, exc = run("corpus", "show", str(path))
    assert code == 2 and isinstance(exc, SystemExit)
    assert "Traceback" not in out
    assert str(path) in out.replace(" ", "") or path.name in out
    assert key in out and reason in out


@pytest.mark.parametrize("args", [
    ("corpus", "show", "r99"),
    ("corpus", "show", ROBOT, "--set", "L1=1000"),
    ("corpus", "show", ROBOT, "--set", "NOPE=3"),
    ("corpus", "show", ROBOT, "--set", "L1"),
])
def test_user_errors_exit_2_without_traceback(args: tuple[str, ...]) -> None:
    code, out, exc = run(*args)
    assert code == 2 and isinstance(exc, SystemExit)
    assert "error:" in out and "Traceback" not in out


def test_check_passes_a_clean_robot() -> None:
    code, out, _ = run("corpus", "check", ROBOT)
    assert code == 0, out
    assert "r01 │ zero pose, posture │ none" in out and "0 of 1 robots" in out


def test_check_lists_the_pairs_of_a_posture_folded_into_itself(tmp_path: Path) -> None:
    folded = tmp_path / "folded.toml"
    folded.write_text(corpus.robot_path(ROBOT).read_text()
                      + "\n[gait]\nx = 0.1\ny = 0.1\nz = 10\n")
    code, out, _ = run("corpus", "check", str(folded))
    assert code == 1, out
    assert "posture │ thigh3 / thigh4 │" in out and "1 of 1 robots" in out


def test_check_of_an_unknown_robot_is_bad_input() -> None:
    code, out, _ = run("corpus", "check", "r99")
    assert code == 2 and "neither a corpus robot" in out
