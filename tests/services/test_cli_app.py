"""The root command: every command listed from its own help line, loaded when it runs;
``--help`` and ``--version`` load no heavy library; pybullet never prints its banner."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from services.cli.app import COMMANDS, app, load

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("pybullet", "ray", "zarr", "zenoh", "trimesh", "scipy", "networkx", "cma", "numpy",
         "manifold3d", "fsspec", "viser")

PROBE = """
import json, sys
sys.argv = ["legbots", *sys.argv[1:]]
from services.cli.app import main
code = 0
try:
    main()
except SystemExit as e:
    code = e.code
print(json.dumps({"code": code, "heavy": sorted(m for m in HEAVY if m in sys.modules)}),
      file=sys.stderr)
""".replace("HEAVY", repr(HEAVY))


def fresh(*args: str) -> tuple[dict[str, object], str]:
    """``legbots ARGS`` in a fresh interpreter: its exit code and heavy imports, stdout."""
    r = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    return json.loads(r.stderr.strip().splitlines()[-1]), r.stdout


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_the_roots_help_line_is_the_commands_own(name: str) -> None:
    cmd = load(name)
    assert cmd.name == name
    assert (cmd.help or "").split("\n\n")[0].strip() == COMMANDS[name].help


def test_the_root_help_lists_every_command_in_order() -> None:
    out = CliRunner().invoke(app, ["--help"], env={"COLUMNS": "200"}).output
    listed = [line.split()[1] for line in out.splitlines()
              if line.startswith("│ ") and line.split()[1] in COMMANDS]
    assert listed == list(COMMANDS)


@pytest.mark.parametrize("args", [["--version"], ["--help"]])
def test_version_and_help_import_no_heavy_library(args: list[str]) -> None:
    info, out = fresh(*args)
    assert info == {"code": 0, "heavy": []}
    assert "legbots" in out and "pybullet build time" not in out


def test_a_command_imports_its_own_module_only() -> None:
    info, out = fresh("runs", "--help")
    assert info["code"] == 0 and "pybullet" not in info["heavy"] and "ray" not in info["heavy"]
    assert "--store" in out


def test_listing_runs_loads_no_mesh_exporter_zarr_ray_or_pybullet(tmp_path: Path) -> None:
    """``legbots runs`` reads ledgers: trimesh (with scipy and networkx, 0.8 s) and zarr
    (0.25 s) load only where a mesh is exported or a payload is read through zarr."""
    info, out = fresh("runs", "--store", str(tmp_path), "--json")
    assert info["code"] == 0 and json.loads(out) == []
    assert not {"trimesh", "scipy", "networkx", "zarr", "ray", "pybullet"} & set(info["heavy"])


def test_pybullet_prints_no_banner_in_a_commands_output() -> None:
    r = subprocess.run([sys.executable, "-c", "from services.cli.app import main; main()",
                        "evaluate", "r01", "--duration", "0.1", "--json"],
                       capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["robot"] == "r01"  # the whole of stdout is the JSON
    assert "pybullet build time" not in r.stdout + r.stderr
