"""Compile cache: cold (empty store) vs warm (all hits) for every solid of every component.

Issue [store]: a hit should cost under 1 % of an evaluation. Figures, on a local
root in /tmp: per solid of ``components.REGISTRY``, the plain compile
(``compile_solid``, no store), the cold compile through the store (build +
publish + read back) and the warm one (verified load), in ms, with the
cold/warm ratio and the bytes the artifact takes; the same for a stand-in
robot record (the xl320 + arm_u pair of the tests, 3 parts + 1 record), and
the warm robot load as a fraction of the stepping time of one 6 s evaluation
(6000 steps of 1 ms at about 20 000 steps/s, ECOSYSTEM §6, so 0.30 s).

The corpus robot r01 is not in yet ([corpus], issue 3): its figures come when
the robot compiler lands; the stand-in pair gives the shape of them.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

from components import REGISTRY
from legbots_core.solid import CompileSettings, compile_solid
from store import address as addr
from store.artifacts import Store, open_store
from store.cache import StoreCache
from store.parts import get_robot
from tests.benchmarks.common import timeit, write
from tests.store._child import compile_robot

SETTINGS = CompileSettings()
EVAL_STEPPING_S = 6000 / 20_000.0  # 6 s at 1 ms per step, ~20 k steps/s (ECOSYSTEM §6)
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
            a = addr.part_address(comp, None, solid.name, SETTINGS)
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


def robot_row() -> dict[str, Any]:
    dirs: list[Path] = []

    def cold() -> None:
        st, d = _fresh()
        dirs.append(d)
        compile_robot(StoreCache(st))

    cold_t = timeit(cold, repeat=REPEAT)
    st, d = _fresh()
    dirs.append(d)
    cache = StoreCache(st)
    a, _, _ = compile_robot(cache)
    warm_all = timeit(lambda: compile_robot(cache), repeat=REPEAT * 3)
    warm_record = timeit(lambda: get_robot(st, a), repeat=REPEAT * 3)
    disk = st.root.size("objects")
    for p in dirs:
        shutil.rmtree(p, ignore_errors=True)
    return {"robot": "stand-in pair (xl320 + arm_u), not r01",
            "cold_ms": cold_t["median_ms"], "warm_parts_and_record_ms": warm_all["median_ms"],
            "warm_record_only_ms": warm_record["median_ms"],
            "cold_over_warm": cold_t["median_ms"] / warm_all["median_ms"],
            "warm_fraction_of_6s_eval": warm_all["median_ms"] / 1e3 / EVAL_STEPPING_S,
            "warm_record_fraction_of_6s_eval": warm_record["median_ms"] / 1e3 / EVAL_STEPPING_S,
            "bytes_in_store": disk}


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
    print(f"stand-in robot: cold {rob['cold_ms']:.1f} ms, "
          f"warm {rob['warm_parts_and_record_ms']:.1f} ms "
          f"(record only {rob['warm_record_only_ms']:.2f} ms), ratio "
          f"{rob['cold_over_warm']:.1f}, warm = {100 * rob['warm_fraction_of_6s_eval']:.2f} % "
          f"of a 6 s evaluation's stepping (record only "
          f"{100 * rob['warm_record_fraction_of_6s_eval']:.2f} %), "
          f"{rob['bytes_in_store']} bytes in the store")
    print("robot r01: pending the corpus ([corpus], issue 3)")
    figures = {"solids": rows, "all_solids": total, "robot": rob,
               "eval_stepping_s": EVAL_STEPPING_S, "r01": "pending the corpus (issue 3)"}
    write(out_dir, "store", figures)
    return figures


if __name__ == "__main__":
    main(Path("bench-results"))
