"""Figures of ``legbots analyze`` (matplotlib, headless Agg): each draws one DataTable.

Every function takes the table the report writes as the figure's CSV and returns PNG
bytes, so what is drawn is what the data file holds. matplotlib is imported here only.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: no display, no GUI toolkit

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from legbots_core.scores import REACH_RADIUS_MM, WAYPOINTS_MM
from services.analysis.claims import Claim
from services.analysis.tables import STATUSES, DataTable

STATUS_COLOURS = {"ok": "#2a9d8f", "unstable": "#e9c46a", "infeasible": "#f4a261",
                  "timeout": "#8d99ae", "failed": "#e63946"}


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _positive(values: Sequence[float]) -> list[float]:
    return [v if v > 0 and math.isfinite(v) else math.nan for v in values]


def _restarts(ax: Any, gens: DataTable, x: str) -> None:
    """Vertical lines where a restart begins, labelled with its regime."""
    xs, runs, regimes = gens.floats(x), gens.column("restart"), gens.column("regime")
    for i in range(len(runs)):
        if i == 0 or runs[i] != runs[i - 1]:
            start = 0.0 if i == 0 else xs[i - 1]
            ax.axvline(start, color="#999", lw=0.8, ls=":")
            ax.text(start, 1.0, f" restart {runs[i]} ({regimes[i]})", rotation=90, va="top",
                    ha="left", fontsize=7, color="#555", transform=ax.get_xaxis_transform())


def convergence(evals: DataTable, gens: DataTable, quantity: str) -> bytes:
    """Best so far and the generation median against evaluations (log score), restarts
    marked; below, the best so far in the task's physical quantity."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True,
                                 gridspec_kw={"height_ratios": [3, 2]})
    a1.semilogy(evals.floats("evaluation"), _positive(evals.floats("score")), ".",
                color="#bbb", ms=3, label="evaluation")
    a1.semilogy(evals.floats("evaluation"), _positive(evals.floats("best_so_far_score")),
                color="#c0189f", lw=2, label="best so far")
    a1.semilogy(gens.floats("evaluations"), _positive(gens.floats("generation_median_score")),
                "o-", color="#264653", ms=3, lw=1, label="generation median")
    _restarts(a1, gens, "evaluations")
    a1.set_ylabel("score (minimized, log)")
    a1.legend(fontsize=8, loc="upper right")
    label = "best so far: waypoints reached (of 4)" if quantity == "waypoints_reached" \
        else "best so far: distance x (mm)"
    a2.plot(evals.floats("evaluation"), evals.floats(f"best_so_far_{quantity}"),
            color="#2a9d8f", lw=2)
    a2.set_ylabel(label)
    a2.set_xlabel("evaluations")
    return _png(fig)


def sigma_population(gens: DataTable) -> bytes:
    """Step size σ (normalized box units, log) and population λ against generations."""
    fig, a1 = plt.subplots(figsize=(7.5, 3))
    g = gens.floats("generation")
    a1.semilogy(g, _positive(gens.floats("sigma")), "o-", ms=3, color="#264653")
    a1.set_xlabel("generation")
    a1.set_ylabel("σ (normalized units, log)")
    a2 = a1.twinx()
    a2.step(g, gens.floats("popsize"), where="mid", color="#e76f51")
    a2.set_ylabel("population λ", color="#e76f51")
    _restarts(a1, gens, "generation")
    return _png(fig)


def failures(gens: DataTable) -> bytes:
    """Evaluations of each status per generation (stacked) and the failure rate."""
    fig, ax = plt.subplots(figsize=(7.5, 3))
    g = np.array(gens.floats("generation"))
    bottom = np.zeros(len(g))
    for st in STATUSES:
        n = np.array(gens.floats(f"n_{st}"))
        if n.sum() > 0:
            ax.bar(g, n, bottom=bottom, color=STATUS_COLOURS[st], label=st, width=0.9)
            bottom += n
    ax.set_xlabel("generation")
    ax.set_ylabel("evaluations")
    ax.legend(fontsize=8, ncol=5, loc="upper center", bbox_to_anchor=(0.5, 1.18))
    return _png(fig)


def best_parameters(table: DataTable) -> bytes:
    """Heat map of the normalized parameters of each generation's best."""
    names = list(table.columns[3:])
    data = np.array([table.floats(n) for n in names]) if names else np.zeros((1, 1))
    fig, ax = plt.subplots(figsize=(7.5, 0.3 * max(len(names), 4) + 1.2))
    im = ax.imshow(data, aspect="auto", vmin=0, vmax=1, cmap="viridis", interpolation="nearest",
                   extent=(0.5, len(table.rows) + 0.5, len(names) - 0.5, -0.5))
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xlabel("generation")
    fig.colorbar(im, ax=ax, label="normalized value (0 min, 1 max of its range)")
    return _png(fig)


def parallel(table: DataTable) -> bytes:
    """Parallel coordinates of the top evaluations (darker is better)."""
    names = list(table.columns[4:])
    fig, ax = plt.subplots(figsize=(max(7.5, 0.5 * len(names)), 3.5))
    n = len(table.rows)
    cmap = plt.get_cmap("magma")
    for k in range(n - 1, -1, -1):
        ys = [table.rows[k][4 + i] for i in range(len(names))]
        ax.plot(range(len(names)), [math.nan if y is None else y for y in ys],
                color=cmap(0.8 * k / max(n - 1, 1)), lw=2.0 if k == 0 else 0.8,
                alpha=1.0 if k == 0 else 0.7)
    ax.set_xticks(range(len(names)), names, rotation=45, fontsize=8)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("normalized value")
    ax.set_title(f"top {n} evaluations (thick: the best)", fontsize=9)
    return _png(fig)


def gait_diagram(table: DataTable) -> bytes:
    """Stance (bars) of each leg against time."""
    legs = list(table.columns[1:])
    t = np.array(table.floats("t_s"))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.02
    fig, ax = plt.subplots(figsize=(7.5, 0.35 * len(legs) + 1.2))
    for i, leg in enumerate(legs):
        on = np.array(table.floats(leg)) > 0.5
        spans, start = [], None
        for k, v in enumerate(on):
            if v and start is None:
                start = k
            if (not v or k == len(on) - 1) and start is not None:
                end = k if not v else k + 1
                spans.append((t[start] - dt / 2, (end - start) * dt))
                start = None
        ax.broken_barh(spans, (i - 0.4, 0.8), color="#264653")
    ax.set_yticks(range(len(legs)), [f"leg {i + 1}" for i in range(len(legs))])
    ax.invert_yaxis()
    ax.set_xlabel("time (s); bars: foot on the ground (stance), gaps: swing")
    return _png(fig)


def joints(table: DataTable, legs: Sequence[Sequence[int]], names: Sequence[str]) -> bytes:
    """Joint angles (solid) against their targets (dashed), one panel per leg."""
    n = max(len(legs), 1)
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 1.6 * n + 0.6), sharex=True, squeeze=False)
    t = table.floats("t_s")
    for ax, (k, leg) in zip(axes[:, 0], enumerate(legs), strict=False):
        for c, j in enumerate(leg):
            colour = f"C{c}"
            ax.plot(t, table.floats(f"{names[j]}_rad"), color=colour, lw=1.2, label=names[j])
            ax.plot(t, table.floats(f"{names[j]}_target_rad"), color=colour, lw=0.8, ls="--")
        ax.set_ylabel(f"leg {k + 1} (rad)", fontsize=8)
        ax.legend(fontsize=6, loc="upper right", ncol=len(leg))
    axes[-1, 0].set_xlabel("time (s); solid: measured angle, dashed: target")
    return _png(fig)


def body_path(table: DataTable, checkpoints: bool) -> bytes:
    """The base's path on the ground (mm); the waypoints for checkpoints."""
    fig, ax = plt.subplots(figsize=(5.5, 5))
    x, y = table.floats("x_mm"), table.floats("y_mm")
    ax.plot(x, y, color="#264653", lw=1.5)
    if x:
        ax.plot(x[0], y[0], "o", color="#2a9d8f", label="start")
        ax.plot(x[-1], y[-1], "s", color="#e76f51", label="end")
    if checkpoints:
        for k, (wx, wy) in enumerate(WAYPOINTS_MM, start=1):
            ax.add_patch(Circle((wx, wy), REACH_RADIUS_MM, fill=False, color="#c0189f"))
            ax.text(wx, wy, str(k), ha="center", va="center", color="#c0189f")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm), forward")
    ax.set_ylabel("y (mm), left")
    ax.legend(fontsize=8)
    return _png(fig)


def foot_loci(table: DataTable) -> bytes:
    """Every foot tip in the body frame: side view (x, z) and top view (x, y)."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 4))
    legs = sorted({int(v) for v in table.column("leg")})
    x, y, z, leg = (np.array(table.floats(c)) for c in ("x_mm", "y_mm", "z_mm", "leg"))
    for k in legs:
        m = leg == k
        a1.plot(x[m], z[m], lw=0.8, label=f"leg {k}")
        a2.plot(x[m], y[m], lw=0.8)
    a1.set_xlabel("x (mm), forward")
    a1.set_ylabel("z (mm), up")
    a1.set_title("side view", fontsize=9)
    a2.set_xlabel("x (mm), forward")
    a2.set_ylabel("y (mm), left")
    a2.set_title("top view", fontsize=9)
    a2.set_aspect("equal", adjustable="datalim")
    a1.legend(fontsize=7)
    return _png(fig)


def claim_figure(c: Claim) -> bytes | None:
    """The figure of a §6 claim (None when it has no data)."""
    t = c.table
    if not t.rows:
        return None
    if c.key == "claim1_phases":
        fig = plt.figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
        ax.scatter(t.floats("p2"), t.floats("p3"), t.floats("p4"), color="#264653")
        ax.scatter(*([v] for v in (0.5, 0.0, 0.5)), color="#e76f51", marker="*", s=120,
                   label="trot")
        if c.extra.get("radii"):
            centre, axes, radii = (np.array(c.extra[k]) for k in ("centre", "axes", "radii"))
            u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
            sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)
            pts = centre + (sphere * radii) @ axes
            ax.plot_wireframe(pts[..., 0], pts[..., 1], pts[..., 2], color="#c0189f", lw=0.3)
        ax.set_xlabel("p2")
        ax.set_ylabel("p3")
        ax.set_zlabel("p4")
        ax.legend(fontsize=8)
        return _png(fig)
    if c.key == "claim2_locus_x":
        fig, ax = plt.subplots(figsize=(6, 3))
        ax.hist(t.floats("lX"), bins=[float(v) for v in np.linspace(-1, 1, 21)], color="#264653")
        ax.axvspan(0, 0.5, color="#2a9d8f", alpha=0.2, label="[0, 0.5]")
        ax.set_xlabel("lX (raised locus fore-aft position, × step)")
        ax.set_ylabel("runs")
        ax.legend(fontsize=8)
        return _png(fig)
    if c.key == "claim6_corpus":
        fig, ax = plt.subplots(figsize=(7.5, 3))
        robots = t.column("robot")
        x = [v if isinstance(v, int | float) else 0.0 for v in t.column("x_mm")]
        colours = ["#2a9d8f" if w else "#e63946" for w in t.column("walks")]
        ax.bar(range(len(robots)), x, color=colours)
        ax.set_xticks(range(len(robots)), robots, rotation=90, fontsize=8)
        ax.set_ylabel("best walk: distance x (mm)")
        ax.set_title("green: walks, red: does not", fontsize=9)
        return _png(fig)
    a, b = t.columns[3], t.columns[4]
    fig, ax = plt.subplots(figsize=(6, 4))
    va, vb = t.floats(a), t.floats(b)
    for k in range(len(va)):
        ax.plot([0, 1], [va[k], vb[k]], "o-", color="#264653", alpha=0.7)
        ax.text(1.03, vb[k], str(t.rows[k][0]), fontsize=7, va="center")
    ax.set_xticks([0, 1], [a, b])
    ax.set_xlim(-0.2, 1.3)
    ax.set_ylabel(c.title)
    return _png(fig)


def pareto(table: DataTable, labels: Sequence[str]) -> bytes:
    """The first two objectives of every ok evaluation (grey) and the Pareto front (line),
    its points coloured by the robot size (Σ morphology, mm)."""
    names = table.columns[1:1 + len(labels)]
    xs, ys = table.floats(names[0]), table.floats(names[1])
    on = [bool(v) for v in table.column("on_front")]
    size = table.floats("robot_size_mm")
    fig, ax = plt.subplots(figsize=(7.0, 4.8))
    ax.plot([x for x, o in zip(xs, on, strict=True) if not o],
            [y for y, o in zip(ys, on, strict=True) if not o], ".", color="#ccc", ms=4,
            label="evaluation")
    front = sorted((x, y, s) for x, y, s, o in zip(xs, ys, size, on, strict=True) if o)
    if front:
        ax.plot([p[0] for p in front], [p[1] for p in front], "-", color="#888", lw=0.8,
                zorder=1)
        sc = ax.scatter([p[0] for p in front], [p[1] for p in front],
                        c=[p[2] for p in front], cmap="viridis", s=28, zorder=2,
                        label="Pareto front")
        fig.colorbar(sc, ax=ax, label="robot size Σ morphology (mm)")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.legend(loc="best", fontsize=8)
    return _png(fig)
