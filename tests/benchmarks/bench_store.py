"""Compile cache: cold (empty store) vs warm (all hits), per solid and for robot r01.

Issue [store]: a hit should cost under 1 % of an evaluation. Figures, on a local
root in /tmp: per solid of ``components.REGISTRY``, the plain compile
(``compile_solid``, no store), the cold compile through the store (build +
publish + read back) and the warm one (verified load), in ms, with the
cold/warm ratio and the bytes the artifact takes. For r01 at the defaults: the
cold compile (empty store), the warm one (one robot record read, a fresh cache
each time), the warm one with every mesh loaded (what a viewer needs), a new
morphology with one parameter changed (most parts hit), the bytes per robot,
and the warm load against what it saves time for, measured in the same run:
6 s of limp PyBullet stepping of the same model and a 6 s walk evaluation.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

from components import REGISTRY, corpus
from legbots_core.robot import compile_cached
from legbots_core.robot.export import whole_mesh
from legbots_core.robot.urdf import write_urdf
from legbots_core.sim.episode import simulate, task
from legbots_core.solid import CompileSettings, compile_solid
from store import address as addr
from store.artifacts import Store, open_store
from store.cache import StoreCache
from tests.benchmarks.bench_compile import step_time_ms
from tests.benchmarks.common import timeit, write

SETTINGS = CompileSettings()
REPEAT = 5


def _fresh() -> tuple[Store, Path]:
    d = Path(tempfile.mkdtemp(prefix="legbots-bench-store-"))
    return open_store(d), d


def solid_rows() -> list[dict[str, Any]]:
    rows = []
    for cname in sorted(REGISTRY):
        comp = REGISTRY[cname]
        for solid in comp.build().solids:
            plain = timeit(lambda s=solid: compile_solid(s, SETTINGS), repeat=REPEAT)
            dirs: list[Path] = []

            def cold(s: Any = solid, c: Any = comp, ds: list[Path] = dirs) -> None:
                st, d = _fresh()
                ds.append(d)
                StoreCache(st).solid(c, None, s, SETTINGS)

            cold_t = timeit(cold, repeat=REPEAT)
            st, d = _fresh()
            dirs.append(d)
            cache = StoreCache(st)
            cache.solid(comp, None, solid, SETTINGS)
            warm_t = timeit(lambda s=solid, c=cache, k=comp: c.solid(k, None, s, SETTINGS),
                            repeat=REPEAT * 3)
            a = addr.solid_address(comp, None, solid, SETTINGS)
            size = next(e.size for e in st.entries() if e.address == a)
            disk = st.root.size("objects")
            for p in dirs:
                shutil.rmtree(p, ignore_errors=True)
            rows.append({"component": cname, "solid": solid.name,
                         "plain_ms": plain["median_ms"], "cold_ms": cold_t["median_ms"],
                         "warm_ms": warm_t["median_ms"],
                         "cold_over_warm": cold_t["median_ms"] / warm_t["median_ms"],
                         "payload_bytes": size, "bytes_with_manifest": disk})
    return rows


def robot_row(rid: str = "r01") -> dict[str, Any]:
    """Robot ``rid`` at the defaults: cold, warm, one parameter changed; against its stepping."""
    spec = corpus.load(rid)
    dirs: list[Path] = []

    def cold() -> None:
        st, d = _fresh()
        dirs.append(d)
        compile_cached(spec, REGISTRY, StoreCache(st), None, SETTINGS)

    cold_t = timeit(cold, repeat=3, warmup=0)
    st, d = _fresh()
    dirs.append(d)
    address, robot = compile_cached(spec, REGISTRY, StoreCache(st), None, SETTINGS)
    warm_t = timeit(lambda: compile_cached(spec, REGISTRY, StoreCache(st), None, SETTINGS),
                    repeat=REPEAT * 3)

    def with_meshes() -> None:
        _, r = compile_cached(spec, REGISTRY, StoreCache(st), None, SETTINGS)
        for k in r.meshes:
            r.meshes[k]

    meshes_t = timeit(with_meshes, repeat=REPEAT)
    record_bytes = next(e.size for e in st.entries("robot"))
    part_bytes = sum(e.size for e in st.entries("part"))
    disk = st.root.size("objects")
    first = spec.params[1]  # L1 for r01: a new morphology, most parts reused
    values = iter(range(int(first.default) + 1, int(first.default) + 100))
    moved_t = timeit(lambda: compile_cached(spec, REGISTRY, StoreCache(st),
                                            {first.name: float(next(values))}, SETTINGS),
                     repeat=3, warmup=0)
    with tempfile.TemporaryDirectory() as tmp:
        urdf = write_urdf(robot, Path(tmp) / rid)
        lowest = float(whole_mesh(robot).bounds_mm[0, 2]) * 1e-3
        limp_ms = min(step_time_ms(urdf, lowest)[1] for _ in range(3))
    eval_ms = timeit(lambda: simulate(robot, {}, task("walk"), seed=1), repeat=3,
                     warmup=0)["best_ms"]
    for p in dirs:
        shutil.rmtree(p, ignore_errors=True)
    return {"robot": rid, "cold_ms": cold_t["median_ms"], "warm_ms": warm_t["median_ms"],
            "warm_with_meshes_ms": meshes_t["median_ms"],
            "one_param_changed_ms": moved_t["median_ms"], "changed_param": first.name,
            "cold_over_warm": cold_t["median_ms"] / warm_t["median_ms"],
            "limp_stepping_6s_ms": limp_ms, "evaluation_6s_ms": eval_ms,
            "warm_fraction_of_stepping": warm_t["median_ms"] / limp_ms,
            "warm_fraction_of_evaluation": warm_t["median_ms"] / eval_ms,
            "record_bytes": record_bytes, "part_bytes": part_bytes, "bytes_in_store": disk,
            "address": address}


def main(out_dir: Path) -> dict[str, Any]:
    rows = solid_rows()
    print(f"{'solid':<22} {'plain':>8} {'cold':>8} {'warm':>8} {'cold/warm':>9} {'bytes':>8}")
    for r in rows:
        print(f"{r['component'] + '/' + r['solid']:<22} {r['plain_ms']:>6.1f}ms "
              f"{r['cold_ms']:>6.1f}ms {r['warm_ms']:>6.2f}ms {r['cold_over_warm']:>9.1f} "
              f"{r['payload_bytes']:>8}")
    cold_sum = sum(r["cold_ms"] for r in rows)
    warm_sum = sum(r["warm_ms"] for r in rows)
    total = {"solids": len(rows), "cold_ms": cold_sum, "warm_ms": warm_sum,
             "cold_over_warm": cold_sum / warm_sum,
             "mean_payload_bytes": sum(r["payload_bytes"] for r in rows) / len(rows)}
    print(f"all {total['solids']} solids: cold {cold_sum:.0f} ms, warm {warm_sum:.1f} ms, "
          f"ratio {total['cold_over_warm']:.0f}, {total['mean_payload_bytes']:.0f} bytes per "
          "part on average")
    rob = robot_row()
    print(f"robot {rob['robot']}: cold {rob['cold_ms']:.0f} ms, warm {rob['warm_ms']:.2f} ms "
          f"(ratio {rob['cold_over_warm']:.0f}; with every mesh {rob['warm_with_meshes_ms']:.1f} "
          f"ms), {rob['changed_param']} changed {rob['one_param_changed_ms']:.0f} ms")
    print(f"  warm = {100 * rob['warm_fraction_of_stepping']:.2f} % of 6 s of limp stepping "
          f"({rob['limp_stepping_6s_ms']:.0f} ms), "
          f"{100 * rob['warm_fraction_of_evaluation']:.2f} % of a 6 s walk evaluation "
          f"({rob['evaluation_6s_ms']:.0f} ms)")
    print(f"  bytes: robot record {rob['record_bytes']}, its parts {rob['part_bytes']}, "
          f"on disk {rob['bytes_in_store']}")
    figures = {"solids": rows, "all_solids": total, "robot": rob}
    write(out_dir, "store", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
