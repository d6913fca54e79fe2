"""``legbots store``: info, ls, show, verify [--repair], gc, compile (typer's CliRunner)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from components import REGISTRY
from legbots_core.solid import CompileSettings
from services.cli.store_cmd import app
from store import address as addr
from store.artifacts import MANIFEST, object_prefix, open_store

runner = CliRunner()
ARM = REGISTRY["arm_u"]


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return tmp_path / "store"


def _run(*args: str) -> tuple[int, str]:
    r = runner.invoke(app, list(args))
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception
    return r.exit_code, " ".join(r.output.split())  # rich wraps long lines


def test_compile_then_hit_info_ls_and_show(root: Path) -> None:
    code, out = _run("compile", "arm_u", "--set", "Height=30", "--store", str(root))
    a = addr.part_address(ARM, {"Height": 30}, "u", CompileSettings())
    assert code == 0 and f"{a} u built" in out
    code, out = _run("compile", "arm_u", "--set", "Height=30.4", "--store", str(root))
    assert code == 0 and f"{a} u hit" in out
    code, out = _run("info", "--store", str(root), "--json")
    info = json.loads(out)
    assert info["counts"] == {"part": 1} and info["root"] == str(root.resolve())
    assert (info["counters"]["hits"], info["counters"]["misses"]) == (1, 1)
    code, out = _run("ls", "--store", str(root), "--kind", "part")
    assert code == 0 and a in out and "1 artifact(s)" in out
    code, out = _run("ls", "--store", str(root), "--kind", "robot", "--json")
    assert json.loads(out) == []
    code, out = _run("show", a, "--store", str(root), "--json")
    shown = json.loads(out)
    assert shown["kind"] == "part" and shown["key"]["params"]["Height"] == 30
    assert shown["contents"]["solid"]["name"] == "u" and shown["contents"]["voxels"] > 0


def test_the_store_root_comes_from_the_environment(root: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LEGBOTS_STORE", str(root))
    assert _run("compile", "xl320")[0] == 0
    code, out = _run("info")
    assert code == 0 and str(root.resolve()) in out and "parts" in out
    assert len(list(open_store(root).entries())) == 2


@pytest.mark.parametrize("bad", ["../../etc", "ABC..", "0" * 63, "Z" * 64])
def test_show_rejects_a_bad_address_with_status_2_and_no_traceback(root: Path, bad: str) -> None:
    code, out = _run("show", bad, "--store", str(root))
    assert code == 2
    assert "invalid address" in out and "Traceback" not in out
    assert not root.exists()


def test_show_of_an_absent_address_is_a_user_error(root: Path) -> None:
    root.mkdir(parents=True, exist_ok=True)
    code, out = _run("show", "0" * 64, "--store", str(root))
    assert code == 2 and "not in the store" in out


def test_verify_finds_a_flipped_byte_and_repair_quarantines_it(root: Path) -> None:
    assert _run("compile", "arm_u", "--store", str(root))[0] == 0
    assert _run("verify", "--store", str(root)) == (0, "1 artifact(s) checked, 0 problem(s)")
    a = addr.part_address(ARM, None, "u", CompileSettings())
    st = open_store(root)
    m = json.loads((root / object_prefix(a) / MANIFEST).read_text())
    chunk = root / object_prefix(a) / m["payload"] / "vertices" / "c" / "0" / "0"
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x10
    chunk.write_bytes(bytes(data))
    code, out = _run("verify", "--store", str(root))
    assert code == 1 and "payload digest mismatch" in out and "1 problem(s)" in out
    code, out = _run("verify", "--repair", "--store", str(root))
    assert code == 0 and "(quarantined)" in out and "1 problem(s), 1 repaired" in out
    assert st.addresses() == [] and len(st.root.children("quarantine")) == 1
    assert _run("verify", "--store", str(root))[0] == 0
    code, out = _run("compile", "arm_u", "--store", str(root))  # rebuilt on demand
    assert "built" in out and st.verify(a) is None


def test_compile_after_repair_rebuilds_the_quarantined_part_of_a_robot(root: Path) -> None:
    code, out = _run("compile", "r01", "--pitch", "2", "--store", str(root))
    assert code == 0 and "built" in out
    st = open_store(root)
    [rec] = list(st.entries("robot"))
    robot, part = rec.address, rec.refs[0]
    m = json.loads((root / object_prefix(part) / MANIFEST).read_text())
    chunk = root / object_prefix(part) / m["payload"] / next(
        k for k in sorted(m["files"]) if k.startswith("vertices/c/"))
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x10
    chunk.write_bytes(bytes(data))
    code, out = _run("verify", "--store", str(root))
    assert code == 1
    assert f"robot {robot[:12]} (r01) references corrupt part {part[:12]}" in out
    code, out = _run("verify", "--repair", "--store", str(root))
    assert code == 0 and "2 problem(s), 2 repaired" in out
    assert _run("verify", "--store", str(root))[0] == 0
    code, out = _run("compile", "r01", "--pitch", "2", "--store", str(root))
    assert code == 0 and f"{robot} robot r01 built (1 part(s) built," in out
    assert st.verify(part) is None and st.verify(robot) is None
    assert _run("compile", "r01", "--pitch", "2", "--store", str(root)) == (
        0, f"{robot} robot r01 hit")


def test_compile_of_a_robot_whose_part_is_gone_says_it_rebuilt_it(root: Path) -> None:
    assert _run("compile", "r01", "--pitch", "2", "--store", str(root))[0] == 0
    st = open_store(root)
    [rec] = list(st.entries("robot"))
    st.quarantine(rec.refs[0])  # as a read that found it corrupt does
    code, out = _run("verify", "--store", str(root))
    assert code == 1 and (f"robot {rec.address[:12]} (r01) references missing part "
                          f"{rec.refs[0][:12]}") in out
    code, out = _run("compile", "r01", "--pitch", "2", "--store", str(root))
    assert code == 0 and "rebuilt 1 missing part(s)" in out
    assert st.verify(rec.refs[0]) is None
    assert _run("verify", "--store", str(root))[0] == 0


def test_gc_dry_run_and_age(root: Path) -> None:
    assert _run("compile", "xl320", "--store", str(root))[0] == 0
    code, out = _run("gc", "--store", str(root), "--older-than", "0", "--dry-run")
    assert code == 0 and "would delete 2" in out
    assert len(list(open_store(root).entries())) == 2
    code, out = _run("gc", "--store", str(root), "--older-than", "0")
    assert code == 0 and "deleted 2" in out
    assert list(open_store(root).entries()) == []
    code, out = _run("gc", "--store", str(root), "--max-size", "-1")
    assert code == 2 and "non-negative" in out


def test_bad_kind_and_bad_component_are_user_errors(root: Path) -> None:
    code, out = _run("ls", "--kind", "../x", "--store", str(root))
    assert code == 2 and "expected one of part, robot" in out
    code, out = _run("compile", "arm_x", "--store", str(root))
    assert code == 2 and "no such component" in out and "Traceback" not in out


def test_the_group_is_registered_in_the_main_app() -> None:
    from services.cli.app import app as main_app

    r = runner.invoke(main_app, ["store", "--help"])
    assert r.exit_code == 0
    for cmd in ("info", "ls", "show", "verify", "gc"):
        assert cmd in r.output


def test_an_unusable_root_url_is_a_user_error() -> None:
    code, out = _run("info", "--store", "nosuchprotocol://x/y")
    assert code == 2 and "Protocol not known" in out and "Traceback" not in out
