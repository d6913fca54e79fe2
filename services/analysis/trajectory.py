"""The best evaluation of a run as a trajectory: re-simulated, or read from a recording.

The re-simulation goes through the path ``legbots replay`` takes
(:func:`services.replay.replay_evaluation` with ``record``): the same request,
the same settings, one BLAS thread, so its score is the ledger's bit for bit, and the
report says whether it is. A recording (``legbots replay RUN --record FILE.zarr``, or
one this module wrote before into the report's directory) whose ``run`` and
``candidate_id`` match the best is read instead of simulating again.

Tables (times s at the control rate; positions mm):

- ``gait``: per leg, 1 while its foot touches the ground (stance), 0 in swing;
- ``joints``: every joint's measured angle and its target, rad;
- ``path``: the base on the ground, relative to its first recorded position (the
  checkpoints' waypoints are relative to the start);
- ``feet``: every foot tip in the body frame (x forward, y left, z up), the loci the
  controller draws.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.analysis.tables import DataTable
from services.evaluation import WorkerContext, ledger_request
from services.replay import pick_evaluation, replay_evaluation
from store.recording import read_recording


@dataclass(frozen=True)
class BestTrajectory:
    """The recorded best of one run.

    Attributes:
        run: the run id.
        candidate: the evaluation's candidate id.
        task: its task.
        source: ``re-simulated`` or the recording's path.
        score: the trajectory's score (None when the recording does not say).
        ledger_score: the ledger's score of the evaluation.
        arrays: the recording's arrays (t_s, link_poses, joint_rad, target_rad, feet).
        joint_names: one per joint column.
        leg_joints: per leg, its joint indices.
        tips: per leg, (link index, tip position in the link frame, mm).
    """

    run: str
    candidate: str
    task: str
    source: str
    score: float | None
    ledger_score: float | None
    arrays: Mapping[str, NDArray[Any]]
    joint_names: tuple[str, ...]
    leg_joints: tuple[tuple[int, ...], ...]
    tips: tuple[tuple[int, tuple[float, float, float]], ...]

    @property
    def faithful(self) -> bool:
        """The trajectory's score is the ledger's, exactly."""
        return self.score is not None and self.score == self.ledger_score


def _matches(path: Path, run: str, candidate: str) -> bool:
    try:
        _, meta = read_recording(path)
    except Exception:  # not a recording (or a torn one): simulate instead
        return False
    return meta.get("run") == run and meta.get("candidate_id") == candidate


def best_trajectory(records: tuple[dict[str, Any], ...], run: str, store: str | None,
                    cache: Path, recordings: tuple[Path, ...] = ()) -> BestTrajectory:
    """The best ok evaluation of ``run`` as a trajectory.

    Args:
        records: the run's ledger records.
        run: its id.
        store: the store root (compiled robots; the robot is compiled when missing).
        cache: where the re-simulated recording is kept (and found next time).
        recordings: recordings to prefer when one matches the best.

    Raises:
        LegbotsError: no problem record, or no ok evaluation.
    """
    problem, rec = pick_evaluation(records, run, None)
    req = ledger_request(problem, rec)
    found = next((p for p in (*recordings, cache) if p.exists()
                  and _matches(p, run, req.candidate_id)), None)
    if found is None:
        replay_evaluation(run, req, None, False, 0.0, cache, store)
        found, source = cache, "re-simulated"
    else:
        source = "re-simulated" if found == cache else str(found)
    arrays, meta = read_recording(found)
    robot, _, _ = WorkerContext(store).robot(req.robot, req.robot_values)
    score = meta.get("score")
    return BestTrajectory(
        run, req.candidate_id, req.task, source,
        float(score) if isinstance(score, int | float) else None,
        float(rec["score"]) if isinstance(rec.get("score"), int | float) else None,
        arrays, tuple(j.name for j in robot.joints),
        tuple(tuple(leg.joints) for leg in robot.legs),
        tuple((robot.tips[leg.tip].link, _xyz(robot.tips[leg.tip].position_mm))
              for leg in robot.legs))


def _rotations(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """(k, 3, 3) rotation matrices of (k, 4) quaternions (x, y, z, w)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def gait_table(b: BestTrajectory) -> DataTable:
    """Stance (1) and swing (0) of each leg against time."""
    t, feet = b.arrays["t_s"], np.asarray(b.arrays["feet"], dtype=bool)
    legs = tuple(f"leg{k + 1}_stance" for k in range(feet.shape[1]))
    rows = tuple((float(t[i]), *(int(v) for v in feet[i])) for i in range(len(t)))
    return DataTable("gait", ("t_s", *legs), rows)


def joints_table(b: BestTrajectory) -> DataTable:
    """Every joint's angle and target (rad) against time."""
    t, q, qt = b.arrays["t_s"], b.arrays["joint_rad"], b.arrays["target_rad"]
    cols = [c for n in b.joint_names for c in (f"{n}_rad", f"{n}_target_rad")]
    rows = tuple((float(t[i]), *(float(v) for j in range(q.shape[1])
                                 for v in (q[i, j], qt[i, j]))) for i in range(len(t)))
    return DataTable("joints", ("t_s", *cols), rows)


def path_table(b: BestTrajectory) -> DataTable:
    """The base's ground path (mm) relative to its first recorded position."""
    t, poses = b.arrays["t_s"], b.arrays["link_poses"]
    xy = (poses[:, 0, :2] - poses[0, 0, :2]) * 1000.0
    return DataTable("path", ("t_s", "x_mm", "y_mm"),
                     tuple((float(t[i]), float(xy[i, 0]), float(xy[i, 1]))
                           for i in range(len(t))))


def feet_table(b: BestTrajectory) -> DataTable:
    """Every foot tip in the body frame (mm) against time: the loci."""
    t, poses = b.arrays["t_s"], np.asarray(b.arrays["link_poses"], dtype=np.float64)
    base_r = _rotations(poses[:, 0, 3:7])
    rows = []
    for leg, (link, tip) in enumerate(b.tips, start=1):
        r = _rotations(poses[:, link, 3:7])
        world = poses[:, link, :3] + r @ (np.asarray(tip) / 1000.0)
        body = np.einsum("kji,kj->ki", base_r, world - poses[:, 0, :3]) * 1000.0
        rows += [(float(t[i]), leg, *(float(v) for v in body[i])) for i in range(len(t))]
    return DataTable("feet", ("t_s", "leg", "x_mm", "y_mm", "z_mm"), tuple(rows))


def stance_fraction(b: BestTrajectory) -> list[float]:
    """Per leg, the fraction of the recorded time its foot is on the ground."""
    feet = np.asarray(b.arrays["feet"], dtype=bool)
    return [float(v) if math.isfinite(v) else 0.0 for v in feet.mean(axis=0)]


def _xyz(v: Any) -> tuple[float, float, float]:
    """A (3,) position as an (x, y, z) tuple."""
    return (float(v[0]), float(v[1]), float(v[2]))
