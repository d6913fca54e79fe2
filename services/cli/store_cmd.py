"""``legbots store``: inspect, verify, fill and clean the artifact store."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer
from rich.markup import escape

from components import REGISTRY, corpus
from legbots_core.component import lookup
from legbots_core.inputs import check_pitch
from legbots_core.robot import compile_cached
from legbots_core.solid import CompileSettings
from services.cli.common import (
    StoreOpt,
    console,
    existing_store,
    fail,
    open_store,
    parse_assignments,
    user_errors,
)
from store import address as addr
from store import maintenance
from store.artifacts import Store
from store.cache import StoreCache

app = typer.Typer(help="Inspect and maintain the content-addressed artifact store.",
                  no_args_is_help=True)

JsonOpt = Annotated[bool, typer.Option("--json", help="Machine-readable output.")]


def _mb(n: int) -> str:
    return f"{n / 1e6:.3f} MB"


@app.command("info")
@user_errors
def info(store: StoreOpt = None, as_json: JsonOpt = False) -> None:
    """Root, artifact counts and sizes by kind, quarantine, runs, summed hit/miss counters."""
    s = maintenance.summary(existing_store(store))
    data = {"root": s.url, "counts": s.counts, "bytes": s.bytes, "quarantined": s.quarantined,
            "runs": s.runs, "counters": s.stats.as_dict()}
    if as_json:
        typer.echo(json.dumps(data, indent=2))
        return
    console.print(f"root         {escape(s.url)}")
    for kind in addr.KINDS:
        console.print(f"{kind + 's':<12} {s.counts.get(kind, 0):>6}  {_mb(s.bytes.get(kind, 0))}")
    console.print(f"quarantined  {s.quarantined:>6}")
    console.print(f"runs         {s.runs:>6}")
    st = s.stats
    console.print(f"counters     hits {st.hits}, misses {st.misses}, corrupt {st.corrupt}, "
                  f"read {_mb(st.bytes_read)}, written {_mb(st.bytes_written)}, "
                  f"build {st.build_s:.2f} s (flushed by finished processes)")


@app.command("ls")
@user_errors
def ls(store: StoreOpt = None,
       kind: Annotated[str | None, typer.Option("--kind", help="part or robot.")] = None,
       as_json: JsonOpt = False) -> None:
    """Every artifact (of one kind): address, kind, bytes, references (--json: more)."""
    if kind is not None and kind not in addr.KINDS:
        raise fail(f"--kind {kind!r}: expected one of {', '.join(addr.KINDS)}")
    entries = list(existing_store(store).entries(kind))
    if as_json:
        typer.echo(json.dumps([{"address": e.address, "kind": e.kind, "size": e.size,
                                "created_unix": e.created_unix, "refs": list(e.refs)}
                               for e in entries], indent=2))
        return
    console.print(f"{'address':<64}  {'kind':<5} {'bytes':>9}  refs", style="bold",
                  soft_wrap=True)
    for e in entries:
        console.print(f"{e.address}  {e.kind:<5} {e.size:>9}  {len(e.refs)}", highlight=False,
                      soft_wrap=True)
    console.print(f"{len(entries)} artifact(s)")


def _describe(kind: str, attrs: dict[str, Any], arrays: dict[str, Any]) -> dict[str, Any]:
    if kind == "part":
        m = attrs["mass"]
        return {"solid": attrs["solid"], "mass_g": m["mass_kg"] * 1e3,
                "volume_mm3": m["volume_m3"] * 1e9, "com_mm": [c * 1e3 for c in m["com_m"]],
                "vertices": int(arrays["vertices"].shape[0]),
                "faces": int(arrays["faces"].shape[0]),
                "voxels": int(arrays["occupancy"].sum()),
                "grid_shape": list(arrays["occupancy"].shape),
                "pitch_mm": attrs["grid"]["pitch_mm"],
                "collision_shapes": len(attrs["collisions"])}
    return {"meta_keys": sorted(attrs.get("meta", {})),
            "arrays": {k: list(v.shape) for k, v in arrays.items()}}


@app.command("show")
@user_errors
def show(address: Annotated[str, typer.Argument(help="64 lowercase hex digits.")],
         store: StoreOpt = None, as_json: JsonOpt = False) -> None:
    """One artifact, verified: its inputs, references and contents."""
    addr.validate(address)
    st = existing_store(store)
    art = st.get(address)
    if art is None:
        raise fail(f"{address}: not in the store {st.url} (or corrupt: see `legbots store verify`)")
    data = {"address": art.address, "kind": art.kind, "size": art.size, "key": dict(art.key),
            "refs": list(art.refs),
            "contents": _describe(art.kind, dict(art.attrs), dict(art.arrays))}
    if as_json:
        typer.echo(json.dumps(data, indent=2))
        return
    for k, v in data.items():
        text = v if isinstance(v, str) else json.dumps(v)
        console.print(f"{k:<9} {escape(str(text))}", highlight=False, soft_wrap=True)


@app.command("verify")
@user_errors
def verify(store: StoreOpt = None,
           repair: Annotated[bool, typer.Option(
               "--repair", help="Quarantine bad artifacts and the records that reference them "
                                "(the next compile rebuilds them).")
           ] = False) -> None:
    """Check every artifact's digests and references; exit 1 if a problem is left unrepaired."""
    st = existing_store(store)
    n = len(st.addresses())
    problems = maintenance.verify_all(st, repair=repair)
    for p in problems:
        tag = " (quarantined)" if p.repaired else ""
        console.print(f"[red]bad[/] {escape(p.reason)}{tag}", highlight=False)
    left = sum(not p.repaired for p in problems)
    fixed = f", {len(problems) - left} repaired" if repair and problems else ""
    console.print(f"{n} artifact(s) checked, {len(problems)} problem(s){fixed}")
    if left:
        raise typer.Exit(1)


@app.command("gc")
@user_errors
def gc(store: StoreOpt = None,
       older_than_days: Annotated[float | None, typer.Option(
           "--older-than", help="Delete unreferenced artifacts older than this many days.")
       ] = None,
       max_size_mb: Annotated[float | None, typer.Option(
           "--max-size", help="Then delete unreferenced artifacts, oldest first, down to MB.")
       ] = None,
       dry_run: Annotated[bool, typer.Option("--dry-run", help="Only say what would go.")
                          ] = False) -> None:
    """Delete what no run ledger references (directly or through a robot), by age or size."""
    if older_than_days is not None and older_than_days < 0:
        raise fail("--older-than must be non-negative")
    if max_size_mb is not None and max_size_mb < 0:
        raise fail("--max-size must be non-negative")
    r = maintenance.gc(existing_store(store),
                       older_than_s=None if older_than_days is None else older_than_days * 86400,
                       max_bytes=None if max_size_mb is None else int(max_size_mb * 1e6),
                       dry_run=dry_run)
    verb = "would delete" if dry_run else "deleted"
    console.print(f"kept {len(r.kept)} referenced artifact(s); {verb} {len(r.deleted)} "
                  f"({_mb(r.freed_bytes)}); {r.tmp_removed} abandoned build(s) removed; "
                  f"{_mb(r.remaining_bytes)} remain")


@app.command("compile")
@user_errors
def compile_(name: Annotated[str, typer.Argument(
                 help="Component name, corpus robot id (r01) or robot file.")],
             set_: Annotated[list[str] | None, typer.Option(
                 "--set", help="Parameter override NAME=VALUE.")] = None,
             pitch: Annotated[float, typer.Option("--pitch", help="Voxel pitch, mm.")] = 1.0,
             store: StoreOpt = None) -> None:
    """Compile a component's solids, or a whole robot, through the store; print addresses."""
    settings = CompileSettings(voxel_pitch_mm=check_pitch(pitch))
    values = parse_assignments(set_)
    st: Store = open_store(store)
    cache = StoreCache(st)
    if (name not in REGISTRY and name in corpus.ids()) or name.endswith(".toml"):
        before = st.stats()
        address, robot = compile_cached(corpus.load(name), REGISTRY, cache, values, settings)
        after = st.stats()
        built, reused = after.misses - before.misses - 1, after.hits - before.hits
        state = ("hit" if after.misses == before.misses
                 else f"rebuilt {built} missing part(s) ({reused} reused)"
                 if after.incomplete > before.incomplete
                 else f"built ({built} part(s) built, {reused} reused)")
        console.print(f"{address}  robot {escape(robot.name)}  {state}", highlight=False)
        st.flush_stats()
        return
    comp = lookup(REGISTRY, name)
    b = comp.build(values)
    for s in b.solids:
        before_hits = st.stats().hits
        cache.solid(comp, values, s, settings)
        hit = "hit" if st.stats().hits > before_hits else "built"
        console.print(f"{cache.solid_address(comp, values, s, settings)}  "
                      f"{escape(s.name)}  {hit}", highlight=False)
    st.flush_stats()
