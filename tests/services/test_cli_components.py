"""`legbots components` and the CLI's error contract (exit status 2, no traceback)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import trimesh
from typer.testing import CliRunner

from components import REGISTRY
from legbots_core import __version__
from legbots_core.geometry import mesh
from services.cli.app import app

runner = CliRunner()


def run(*args: str) -> tuple[int, str]:
    r = runner.invoke(app, list(args))
    return r.exit_code, r.output


def test_version() -> None:
    code, out = run("--version")
    assert code == 0 and __version__ in out


def test_list_shows_every_component_with_ranges() -> None:
    code, out = run("components", "list")
    assert code == 0
    for name in REGISTRY:
        assert name in out
    assert "Height=25 [15..150] mm" in " ".join(out.split())


def test_show_json_reports_quantized_parameters_and_mass() -> None:
    code, out = run("components", "show", "arm_u", "--set", "Height=30.4", "--json")
    assert code == 0
    info = json.loads(out)
    assert info["params"]["Height"] == 30
    assert info["mass_g"] > 0 and {a["name"] for a in info["anchors"]} == {"a", "b"}


def test_show_table() -> None:
    code, out = run("components", "show", "xl320")
    assert code == 0 and "shaft" in out and "16.700" in out


@pytest.mark.parametrize(("args", "needle"), [
    (["components", "show", "arm_u", "--set", "Height=3"], "Height"),
    (["components", "show", "arm_u", "--set", "Hieght=30"], "Hieght"),
    (["components", "show", "arm_u", "--set", "Height"], "NAME=VALUE"),
    (["components", "show", "arm_u", "--set", "Height=abc"], "not a number"),
    (["components", "show", "arm_uu"], "did you mean arm_u"),
    (["components", "export", "arm_u", "--out", "x.obj"], ".obj"),
    (["components", "export", "arm_u", "--part", "nope", "--out", "x.stl"], "nope"),
])
def test_bad_input_exits_2_with_a_message_and_no_traceback(args: list[str], needle: str) -> None:
    code, out = run(*args)
    assert code == 2
    assert needle in " ".join(out.split()) and "Traceback" not in out


@pytest.mark.parametrize("suffix", [".stl", ".3mf"])
def test_export_writes_a_mesh_that_reloads_with_the_same_volume(tmp_path: Path,
                                                                suffix: str) -> None:
    out = tmp_path / f"arm_u{suffix}"
    code, text = run("components", "export", "arm_u", "--set", "Height=40", "--out", str(out))
    assert code == 0, text
    loaded = trimesh.load(out, force="mesh")
    expected = mesh.evaluate(REGISTRY["arm_u"].build({"Height": 40}).assembly()).volume_mm3
    assert loaded.is_watertight
    assert loaded.volume == pytest.approx(expected, rel=1e-4)


def test_the_console_script_exits_2_without_traceback() -> None:
    """The real entry point, in a fresh interpreter."""
    r = subprocess.run([sys.executable, "-c", "from services.cli.app import main; main()",
                        "components", "show", "arm_u", "--set", "Radius=100"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "Radius" in r.stderr and "Traceback" not in r.stderr + r.stdout
