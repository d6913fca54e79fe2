"""The process-wide memos of a warm-store compile: builds, model splits, content keys.

Each memo is held to the computation it replaces (the oracle): the same bits, and
a fresh result wherever an input differs, including in type only (1 against 1.0).
A corrupt artifact in a warm store is still found and rebuilt: the memos hold
inputs and keys, never artifacts.
"""

from __future__ import annotations

from pathlib import Path

from components import REGISTRY, corpus
from legbots_core.component import Build, Component, Model
from legbots_core.geometry import csg
from legbots_core.robot import assembly, compile_cached
from legbots_core.solid import CompileSettings, _split_model, split_placement
from store import address as addr
from store.artifacts import Store, object_prefix, open_store
from store.cache import StoreCache
from store.parts import get_robot
from tests.store._child import COARSE, record_digest

S = CompileSettings()


def _servo() -> Model:
    return REGISTRY["body"].build({"Size": 37}).models[0]


def test_split_placement_memo_gives_the_computed_split_and_fresh_placements() -> None:
    model = _servo()
    own, placement = split_placement(model)
    ref_own, ref_placement = _split_model(model)
    assert ref_placement is not None and placement is not None
    assert own == ref_own and csg.content_digest(own) == csg.content_digest(ref_own)
    assert placement.tobytes() == ref_placement.tobytes()
    placement[0, 3] += 1.0  # the caller's copy: the next split is untouched
    again = split_placement(_servo())[1]
    assert again is not None and again.tobytes() == ref_placement.tobytes()


def test_an_unplaced_solid_splits_to_itself() -> None:
    part = REGISTRY["body"].build().parts[0]
    assert split_placement(part) == (part, None) and split_placement(part)[0] is part
    bare = Model("m", csg.Box((1.0, 2.0, 3.0)), mass_kg=0.01)
    assert split_placement(bare)[0] is bare
    twin = Model("m", csg.Box((1.0, 2.0, 3.0)), mass_kg=0.01)
    assert split_placement(twin)[0] is twin  # equal, but the caller's own object


def test_content_digest_memo_tells_types_apart() -> None:
    as_float = csg.Box((1.0, 2.0, 3.0))
    as_int = csg.Box((1, 2, 3))
    assert as_float == as_int  # equal dataclasses ...
    assert csg.content_digest(as_float) != csg.content_digest(as_int)  # ... not equal data
    for tree in (as_float, as_int):
        csg._DIGESTS.clear()
        fresh = csg.content_digest(tree)
        assert csg.content_digest(tree) == fresh


def test_content_keys_are_the_keys_computed_afresh() -> None:
    model = _servo()
    key = addr.solid_store_key(None, None, model, S)
    fresh = addr.solid_key(_split_model(model)[0], S)
    assert key == fresh
    assert addr.solid_address(None, None, model, S) == addr.digest(fresh)
    key["kind"] = "mutated"  # a caller's copy: the memo is untouched
    assert addr.solid_store_key(None, None, model, S) == fresh
    coarse = addr.solid_address(None, None, model, CompileSettings(voxel_pitch_mm=2.0))
    assert coarse != addr.solid_address(None, None, model, S)
    part = REGISTRY["body"].build().parts[0]
    assert addr.solid_address(None, None, part, S) == addr.digest(addr.solid_key(part, S))


def test_builds_are_memoized_per_component_object_and_exact_parameters() -> None:
    body = REGISTRY["body"]
    values = body.resolve({"Size": 41})
    b = assembly.built(body, values)
    assert assembly.built(body, dict(values)) is b
    other = body.resolve({"Size": 42})
    assert assembly.built(body, other) is not b
    calls: list[dict[str, float]] = []

    def counted(p: object) -> Build:
        calls.append(dict(p))  # type: ignore[call-overload]
        return body.build_fn(p)  # type: ignore[arg-type]

    twin = Component(body.name, body.params, counted, body.doc)  # same name, new object
    assert assembly.built(twin, values) is not b and len(calls) == 1
    assert assembly.built(twin, values) is assembly.built(twin, values) and len(calls) == 1
    as_int = {k: int(v) if float(v).is_integer() else v for k, v in values.items()}
    assembly.built(twin, as_int)  # equal values of another type: built, not taken
    assert len(calls) == 2


def _record(store: Store, values: dict[str, float] | None) -> tuple[str, str]:
    address, _ = compile_cached(corpus.load("r01"), REGISTRY, StoreCache(store), values, COARSE)
    rec = get_robot(store, address)
    assert rec is not None
    return address, record_digest(rec)


def _clear_memos() -> None:
    assembly._BUILDS.clear()
    assembly._MARKERS.clear()
    addr._CONTENT_KEYS.clear()
    csg._DIGESTS.clear()
    import legbots_core.solid as solid

    solid._SPLITS.clear()


def test_a_warm_compile_gives_the_records_of_a_cold_one(tmp_path: Path) -> None:
    # Candidates compiled one after another in a warm store (memos filled) against each
    # compiled alone in a fresh store with empty memos.
    cands = [{"BODY": 30.0}, {"BODY": 30.0, "L1": 52.0}, {"L2": 61.0}, None]
    warm = open_store(tmp_path / "warm")
    got = [_record(warm, v) for v in cands]
    for i, v in enumerate(cands):
        _clear_memos()
        assert _record(open_store(tmp_path / f"cold{i}"), v) == got[i]


def test_a_corrupt_part_in_a_warm_store_is_found_and_rebuilt(tmp_path: Path) -> None:
    st = open_store(tmp_path / "store")
    a1, _ = _record(st, {"BODY": 30.0})
    rec = get_robot(st, a1)
    assert rec is not None
    # Corrupt a payload file of every part the next candidate shares (same size: a flip).
    shared = sorted({a for k, a in rec.meta["meshes"].items() if not k.startswith("body-")})
    assert shared
    assert st.root.local is not None
    for part in shared:
        pdir = st.root.local / object_prefix(part)
        chunk = max((f for f in pdir.rglob("*") if f.is_file() and f.suffix != ".json"),
                    key=lambda f: f.stat().st_size)
        raw = bytearray(chunk.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        chunk.write_bytes(bytes(raw))
    before = st.stats().corrupt
    a2, d2 = _record(st, {"BODY": 31.0})  # a new robot: its unchanged parts are looked up
    assert st.stats().corrupt - before == len(shared)  # every one found ...
    assert all(st.verify(p) is None for p in shared)  # ... and rebuilt, valid
    _clear_memos()
    assert _record(open_store(tmp_path / "cold"), {"BODY": 31.0}) == (a2, d2)
    assert all(st.contains(p) for p in shared)
