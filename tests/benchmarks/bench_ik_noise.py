"""The noise floor of the corpus walks under the IK's rounding (docs/ik.md, Noise).

Issue [sim-speed]: where the IK changes, the walking figures of bench_corpus_walk
must stay within noise. The C kernel that defines ``ik = "dls"`` differs from
numpy's ``legs.ik_batch`` by rounding (about 1e-15 to 1e-12 rad per solve, more on
the stopping rule's knife edges), and a walk is chaotic: contacts amplify any
difference. This measures how far the walks move under a difference of that size
with the numpy IK itself: the same corpus walks as bench_corpus_walk (default gaits,
then r01 hand-picked) with ik_batch, unperturbed and with its angles perturbed after
every tick by independent N(0, DELTA_RAD²) per joint (seeds 1..N_PERTURBED). The
spread (max − min) of x_mm over those runs is the noise the kernel's figures are
compared with.

The Controller that ``simulate`` builds is swapped for one running ik_batch (the
numpy IK the kernel replaced) for the duration of the runs; nothing else changes.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from components import corpus
from legbots_core.gait import Gait, Steering, foot_targets
from legbots_core.robot import CompiledRobot
from legbots_core.sim import episode
from legbots_core.sim.legs import ik_batch
from tests.benchmarks import bench_corpus_walk
from tests.benchmarks.common import write

DELTA_RAD = 1e-12
N_PERTURBED = 3


class NumpyController(episode.Controller):
    """The controller with the numpy IK (ik_batch per group), its angles perturbed
    by N(0, delta²) after every tick when ``noise_seed`` is given."""

    noise_seed: int | None = None

    def __init__(self, robot: CompiledRobot, gait: Gait, ik: str = "dls", seed: int = 1) -> None:
        super().__init__(robot, gait, ik, seed)
        if ik != "dls":
            raise ValueError("the numpy controller runs ik = 'dls' only")
        self.noise = (np.random.default_rng(self.noise_seed)
                      if self.noise_seed is not None else None)

    def targets(self, t_s: float, steering: Steering | None = None) -> np.ndarray:
        feet = foot_targets(self.gait, self.rest_mm, t_s, steering)
        for g in self.groups:
            self.q[g.joints] = ik_batch(g, feet[list(g.legs)], self.q[g.joints])
        if self.noise is not None:
            self.q += DELTA_RAD * self.noise.standard_normal(self.q.shape)
        return self.q.copy()


@contextmanager
def numpy_ik(noise_seed: int | None) -> Iterator[None]:
    """``simulate`` builds a :class:`NumpyController` within the block."""
    with controller(type("Perturbed", (NumpyController,), {"noise_seed": noise_seed})):
        yield


def walks(label: str) -> list[dict[str, Any]]:
    """The corpus walks of bench_corpus_walk: x_mm, status and score per case."""
    rows = []
    for rid, gait in bench_corpus_walk.cases():
        _, res, wall = bench_corpus_walk.walk(rid, gait)
        rows.append({"robot": rid, "gait": "hand-picked" if gait is not None else "default",
                     "variant": label, "status": str(res.status.value),
                     "x_mm": res.terms.get("x_mm"), "score": res.score, "wall_s": wall})
        print(f"  {label:10} {rid} {rows[-1]['gait']:11} x {rows[-1]['x_mm']:8.1f} mm "
              f"{rows[-1]['status']}", flush=True)
    return rows


def main(out_dir: Path) -> dict[str, Any]:
    runs: dict[str, list[dict[str, Any]]] = {}
    for seed in [None, *range(1, N_PERTURBED + 1)]:
        label = "numpy" if seed is None else f"numpy+δ{seed}"
        with numpy_ik(seed):
            runs[label] = walks(label)
    labels = list(runs)
    table = []
    for i, base in enumerate(runs["numpy"]):
        xs = [runs[lb][i]["x_mm"] for lb in labels]
        table.append({"robot": base["robot"], "gait": base["gait"],
                      **{lb: runs[lb][i]["x_mm"] for lb in labels},
                      "spread_mm": max(xs) - min(xs),
                      "statuses": sorted({runs[lb][i]["status"] for lb in labels})})
    print(f"{'robot':6} {'gait':11} " + " ".join(f"{lb:>9}" for lb in labels) + f" {'spread':>7}")
    for r in table:
        print(f"{r['robot']:6} {r['gait']:11} " + " ".join(f"{r[lb]:9.1f}" for lb in labels)
              + f" {r['spread_mm']:7.1f}")
    figures = {"delta_rad": DELTA_RAD, "variants": labels, "table": table, "runs": runs}
    write(out_dir, "ik_noise", figures)
    return figures


class PerturbedKernelController(episode.Controller):
    """The controller as it is (the C kernel), its angles perturbed as above."""

    noise_seed: int = 0

    def __init__(self, robot: CompiledRobot, gait: Gait, ik: str = "dls", seed: int = 1) -> None:
        super().__init__(robot, gait, ik, seed)
        self.noise = np.random.default_rng(self.noise_seed)

    def targets(self, t_s: float, steering: Steering | None = None) -> np.ndarray:
        super().targets(t_s, steering)
        self.q += DELTA_RAD * self.noise.standard_normal(self.q.shape)
        return self.q.copy()


@contextmanager
def controller(cls: type[episode.Controller]) -> Iterator[None]:
    """``simulate`` builds a ``cls`` within the block."""
    saved = episode.Controller
    episode.Controller = cls  # type: ignore[misc]
    try:
        yield
    finally:
        episode.Controller = saved  # type: ignore[misc]


def _x_mm(robot: CompiledRobot, gait: Any, cls: type[episode.Controller]) -> float:
    with controller(cls):
        res = episode.simulate(robot, gait, episode.task("walk"))
    return float(res.terms["x_mm"])


def seeds(rids: list[str], n: int, out_dir: Path) -> dict[str, Any]:
    """More samples for a few robots: n perturbed walks with each IK, and the two
    unperturbed ones (``python -m tests.benchmarks.bench_ik_noise --seeds N r12 ...``)."""
    out: dict[str, Any] = {}
    for rid in rids:
        spec = corpus.load(rid)
        robot = corpus.compile(spec)
        numpy_cls = [type("P", (NumpyController,), {"noise_seed": k}) for k in range(1, n + 1)]
        kernel_cls = [type("K", (PerturbedKernelController,), {"noise_seed": k})
                      for k in range(1, n + 1)]
        plain = {"numpy": _x_mm(robot, spec.gait, NumpyController),
                 "kernel": _x_mm(robot, spec.gait, episode.Controller)}
        pert = {"numpy": [_x_mm(robot, spec.gait, c) for c in numpy_cls],
                "kernel": [_x_mm(robot, spec.gait, c) for c in kernel_cls]}
        out[rid] = {"plain": plain, "perturbed": pert}
        for ik in ("numpy", "kernel"):
            xs = np.array(pert[ik])
            print(f"{rid} {ik:6} unperturbed {plain[ik]:8.1f}  perturbed ×{n}: min {xs.min():8.1f} "
                  f"median {np.median(xs):8.1f} max {xs.max():8.1f} sd {xs.std(ddof=1):6.1f}",
                  flush=True)
    write(out_dir, "ik_noise_seeds", {"delta_rad": DELTA_RAD, "n": n, "robots": out})
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=Path("bench-results"))
    ap.add_argument("--seeds", type=int, default=0, help="perturbed walks per IK (with robots)")
    ap.add_argument("robots", nargs="*")
    args = ap.parse_args()
    if args.robots:
        seeds(args.robots, args.seeds or 8, args.out)
    else:
        main(args.out)
