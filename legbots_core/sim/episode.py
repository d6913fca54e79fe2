"""One evaluation: a compiled robot walking with the generic controller in PyBullet.

The loop (paper §4–5; docs/facts.md, Controller and Servo model): every 1 ms step the
servo model turns position targets into joint torques; at 50 Hz the controller
computes foot targets (legbots_core.gait) and the per-leg IK turns them into
joint targets, warm-started from the previous ones. The body trajectory, the
energy Σ|τ|·Δt and the contact impulse C (self-collisions and ground contacts
of non-foot links) are sampled at 50 Hz and scored by a pure score function
(legbots_core.scores).

A simulation that explodes (NaN, bodies flying off, exploding contact forces)
stops early with status ``unstable`` and the scores module's penalty, graded by
how early it blew up; it never raises. A candidate whose links interpenetrate at
the start or at the posture (deeper than ``SimSettings.max_start_overlap_mm``) is
caught before the first step by closest-point queries in the world the episode
builds anyway (a few ms): status ``infeasible``, the penalty graded by the depth,
nothing stepped. Everything is deterministic given its inputs: a
fresh PyBullet world per evaluation (docs/ecosystem.md §6: fresh worlds are
bit-deterministic), a seeded generator for the stochastic IK.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from legbots_core.errors import LegbotsError
from legbots_core.gait import (
    Gait,
    Steering,
    gait_from_values,
    heading_error,
    steer,
    steering_from_values,
)
from legbots_core.ranges import check_ranges, ranged
from legbots_core.robot.kinematics import LegChain, fk, ik_stochastic, leg_chain
from legbots_core.robot.model import CompiledRobot
from legbots_core.scores import (
    WAYPOINTS_MM,
    ScoreResult,
    Status,
    Trajectory,
    get_score,
    next_waypoint,
    penalized,
)
from legbots_core.servo import ServoBank, ServoParams
from legbots_core.sim.legs import dls_kernel, feet_kernel, group_legs
from legbots_core.sim.steploop import c_loop
from legbots_core.sim.world import PhysicsSettings, World, collision_pairs

Array = NDArray[np.float64]
FrameCallback = Callable[[float, Array], None]
"""on_frame(sim time s, (n_links, 7) link poses: x, y, z m, qx, qy, qz, qw)."""
FrameGate = Callable[[float], bool]
"""frame_due(sim time s): whether the frame of this tick is wanted (False: no poses read)."""


class TaskError(LegbotsError):
    """An unknown task or score."""


@dataclass(frozen=True)
class Task:
    """An experiment (docs/facts.md, Experiments and scores).

    Attributes:
        name: ``walk`` (forward along +X) or ``checkpoints``.
        score: a name of legbots_core.scores.SCORES.
        duration_s: episode length, s.
    """

    name: Literal["walk", "checkpoints"]
    score: str
    duration_s: float

    def __post_init__(self) -> None:
        if self.name not in ("walk", "checkpoints"):
            raise TaskError(f"unknown task {self.name!r} (walk, checkpoints)")
        get_score(self.score)
        if not self.duration_s > 0:
            raise TaskError(f"task duration must be positive, got {self.duration_s}")


TASKS: Mapping[str, Task] = {
    "walk": Task("walk", "distance", 6.0),
    "walk-energy": Task("walk", "distance-energy", 6.0),
    "checkpoints": Task("checkpoints", "checkpoints", 15.0),
    "checkpoints-energy": Task("checkpoints", "checkpoints-energy", 15.0),
}


def task(name: str, duration_s: float | None = None) -> Task:
    """A named task, optionally with another duration.

    Raises:
        TaskError: unknown name.
    """
    if name not in TASKS:
        raise TaskError(f"unknown task {name!r}; known: {', '.join(TASKS)}")
    t = TASKS[name]
    return t if duration_s is None else Task(t.name, t.score, duration_s)


START_STATES = ("zero-pose", "posture")
"""Where an episode starts (see :attr:`SimSettings.start`)."""


@dataclass(frozen=True)
class SimSettings:
    """Everything but the robot and the gait that determines an evaluation.

    Attributes:
        physics: PyBullet settings.
        servo: servo model constants (its dt must equal the physics step).
        control_hz: controller (IK) rate, Hz.
        ik: ``dls`` (fast) or ``stochastic`` (the paper's; uses the seed).
        max_height_m: the base flying higher than this is unstable.
        max_speed_m_s: a base faster than this is unstable.
        max_contact_n: a contact normal-force sum above this is unstable.
        start: the robot's state when the world is built. ``zero-pose`` (the paper's,
            docs/facts.md Physics): every joint at 0, the lowest point ``physics.clearance_mm``
            above the ground, at rest; the servos then bring it to the controller's
            posture. ``posture``: built at the controller's first joint targets instead
            (the lowest point at the same clearance).
        max_start_overlap_mm: a candidate whose collided links interpenetrate deeper
            than this (mm) at the start state or at the posture is ``infeasible``: it
            scores the penalty graded by the deepest overlap and is not stepped.
            ``None`` (or ∞) turns the check off. The default, 5 mm, rejects legs
            inside the body (r21 before its fix: 13.1 mm; r22 before its fix:
            14.6 mm) and no candidate seen walking: no corpus robot at its defaults overlaps at
            all, and from the zero pose the servos stop a shallow posture overlap at
            contact. Sampled postures of r01, r03, r06 and r12 (x, y in [0.2, 1.5],
            z in [0, 120] mm, 2 s walks) overlapping by 0.6-6.7 mm crawled
            (C 4.9-242 N·s) but one: r03 at 4.7 mm walked 187 mm with C = 0, so a
            1-2 mm threshold would reject candidates that simulate fine, and the
            crawl factor already grades the shallow ones.
    """

    physics: PhysicsSettings = field(default_factory=PhysicsSettings)
    servo: ServoParams = field(default_factory=ServoParams)
    control_hz: float = ranged(50.0, 0.0, 1000.0, low_open=True)
    ik: Literal["dls", "stochastic"] = "dls"
    max_height_m: float = ranged(2.0, 0.0, 1e3, low_open=True)
    max_speed_m_s: float = ranged(20.0, 0.0, 1e3, low_open=True)
    max_contact_n: float = ranged(1e4, 0.0, 1e9, low_open=True)
    start: Literal["zero-pose", "posture"] = "zero-pose"
    max_start_overlap_mm: float | None = ranged(5.0, 0.0, 1000.0, optional=True)

    def __post_init__(self) -> None:
        check_ranges(self, "simulation setting")  # the bounds the experiment files are held to
        if self.start not in START_STATES:
            raise LegbotsError(f"unknown start state {self.start!r} "
                               f"({', '.join(START_STATES)})")
        if not math.isclose(self.servo.dt_s, self.physics.dt_s):
            raise LegbotsError("the servo period must equal the physics step")
        if self.ik not in ("dls", "stochastic"):
            raise LegbotsError(f"unknown IK method {self.ik!r} (dls, stochastic)")
        steps = round(1.0 / (self.control_hz * self.physics.dt_s))
        if steps < 1 or not math.isclose(steps * self.control_hz * self.physics.dt_s, 1.0):
            raise LegbotsError("the control period must be a whole number of physics steps")

    @property
    def steps_per_control(self) -> int:
        """Physics steps per controller tick."""
        return round(1.0 / (self.control_hz * self.physics.dt_s))


@dataclass(frozen=True, eq=False)
class Recording:
    """A recorded trajectory at the control rate.

    Attributes:
        t_s: (k,) times, s.
        link_poses: (k, n_links, 7) world poses (x, y, z m; qx, qy, qz, qw).
        joint_rad: (k, n_joints) measured joint angles, rad.
        target_rad: (k, n_joints) joint targets, rad.
        feet: (k, n_legs) bool, leg's foot on the ground.
    """

    t_s: Array
    link_poses: Array
    joint_rad: Array
    target_rad: Array
    feet: NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class EvalResult:
    """Outcome of one evaluation.

    Attributes:
        score: value to minimize (a penalty unless ``status`` is ok).
        status: ok, unstable, infeasible (nothing stepped), timeout or failed.
        terms: every score term plus episode figures (sim_time_s, steps, ...).
        timings: wall seconds (``setup_s``, ``sim_s``).
        recording: the trajectory when asked for.
    """

    score: float
    status: Status
    terms: Mapping[str, float]
    timings: Mapping[str, float]
    recording: Recording | None = None


def _yaw(q: Array) -> float:
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class Controller:
    """The generic controller bound to one robot: gait -> joint targets (rad).

    Args:
        robot: the compiled robot.
        gait: controller parameters (as many legs as the robot).
        ik: ``dls`` or ``stochastic``.
        seed: seeds the stochastic IK.
    """

    def __init__(self, robot: CompiledRobot, gait: Gait, ik: str = "dls", seed: int = 1) -> None:
        if gait.n_legs != len(robot.legs):
            raise LegbotsError(f"the gait has {gait.n_legs} legs, {robot.name} has "
                               f"{len(robot.legs)}")
        self.robot, self.gait, self.ik = robot, gait, ik
        self.chains: list[LegChain] = [leg_chain(robot, i) for i in range(len(robot.legs))]
        self.groups = group_legs(self.chains)
        self.kernel = dls_kernel(self.groups)
        self.rest_mm = np.array([fk(c, np.zeros(c.dof)) for c in self.chains])
        self.feet = feet_kernel(gait, self.rest_mm)
        self.feet_mm = np.empty((len(robot.legs), 3))
        self.q = np.zeros(len(robot.joints))
        self.rng = np.random.default_rng(seed)
        self.straight = Steering(gait.dx_mm)  # no steering: the gait's own stride

    def targets(self, t_s: float, steering: Steering | None = None) -> Array:
        """(n_joints,) joint targets at time t (warm-started from the last call).

        The feet are ``foot_targets(gait, rest_mm, t_s, steering)`` and the ``dls`` IK
        is ``legs.ik_batch`` on every group, both compiled (docs/ik.md).
        """
        s = steering if steering is not None else self.straight
        feet = self.feet_mm
        self.feet.at(feet, t_s, s.dx_mm, s.dy_mm, s.dtheta_rad)
        if self.ik == "dls":
            self.kernel.solve(self.q, feet)
        else:
            for chain, target in zip(self.chains, feet, strict=True):
                idx = list(chain.joints)
                self.q[idx] = ik_stochastic(chain, target, self.q[idx], self.rng)
        return self.q.copy()


def simulate(robot: CompiledRobot, gait_values: Mapping[str, float] | None, the_task: Task,
             settings: SimSettings | None = None, seed: int = 1,
             on_frame: FrameCallback | None = None, record: bool = False,
             frame_due: FrameGate | None = None) -> EvalResult:
    """Evaluate a robot with a gait on a task.

    Args:
        robot: the compiled robot.
        gait_values: controller parameters by name (defaults for missing ones).
        the_task: the experiment.
        settings: simulation settings (defaults: the paper's).
        seed: seeds everything random in the evaluation.
        on_frame: called at the control rate with (sim time, link poses).
        record: keep the trajectory in the result.
        frame_due: asked at each control tick before ``on_frame``; False skips that
            frame and the link poses it would need (about 40 µs a tick, 1.1 % of a default
            r01 walk: a publisher nobody watches, or one over its rate, takes no frame).

    Returns:
        The result; an explosion gives status ``unstable`` and a penalty; links
        interpenetrating at the start or the posture deeper than
        ``settings.max_start_overlap_mm`` give ``infeasible``, its penalty graded by the
        depth and terms ``overlap_depth_mm``, ``overlap_pairs``, with no step taken.

    Raises:
        ParameterError: a gait parameter is unknown or out of range (bad input,
            raised before anything is simulated).
    """
    s = settings or SimSettings()
    t0 = time.perf_counter()
    gait = gait_from_values(len(robot.legs), gait_values)
    ctrl = Controller(robot, gait, s.ik, seed)
    checkpoints = the_task.name == "checkpoints"
    gains = steering_from_values(dict(gait_values or {}), gait.dx_mm) if checkpoints else None
    steering = Steering() if checkpoints else None
    q_target = ctrl.targets(0.0, steering)
    dt = s.physics.dt_s
    n_ctrl = round(the_task.duration_s * s.control_hz)
    per = s.steps_per_control
    foot_of_leg = [robot.tips[leg.tip].link for leg in robot.legs]

    ts, xy, energy, impulse = [0.0], [], [0.0], [0.0]
    rec: dict[str, list[Array]] = {"t": [], "poses": [], "q": [], "target": [], "feet": []}
    status = Status.OK
    reason = ""
    q_start = np.zeros(len(robot.joints)) if s.start == "zero-pose" else q_target
    with World(robot, s.physics, q_start) as world:
        overlap = start_overlap(world, s, q_start, q_target)
        if overlap is not None:
            status, n_ctrl = Status.INFEASIBLE, 0
        setup = time.perf_counter() - t0
        servo = ServoBank(s.servo, q_start)
        start, _ = world.base_pose()
        xy.append(np.zeros(2))
        waypoint = 0
        c_impulse = 0.0
        t_sim0 = time.perf_counter()
        step = 0
        # The 1 ms loop: in C when it can be (legbots_core.sim.steploop, bit-identical:
        # the same servo state, torques, contact sums and impulse), else in Python with
        # its calls bound once (a method lookup per call is a few per cent of a step).
        fast = c_loop(world.loop_ids(), servo, dt) if n_ctrl > 0 else None
        read, torques, apply = world.joint_angles, servo.step, world.apply_torques
        advance, normals = world.step, world.contact_normals
        for tick in range(n_ctrl):
            if fast is not None:
                c_impulse, self_n, ground_n = fast.run(per, q_target, c_impulse)
            else:
                for _ in range(per):
                    apply(torques(read(), q_target))
                    advance()
                    self_n, ground_n = normals()
                    c_impulse += (self_n + ground_n) * dt
            step += per
            t = step * dt
            pos, orn = world.base_pose()
            v, _ = world.base_velocity()
            bad = _instability(pos, v, self_n + ground_n, s)
            if bad:
                status, reason = Status.UNSTABLE, bad
                break
            rel = (pos[:2] - start[:2]) * 1e3
            ts.append(t)
            xy.append(rel)
            energy.append(servo.energy_nms)
            impulse.append(c_impulse)
            if checkpoints:
                assert gains is not None and steering is not None
                waypoint = next_waypoint(waypoint, rel)
                if waypoint >= len(WAYPOINTS_MM):
                    break
                steering = steer(steering, heading_error(rel, _yaw(orn),
                                                         WAYPOINTS_MM[waypoint]), gains)
            q_target = ctrl.targets(t, steering)
            frame = on_frame if frame_due is None or on_frame is None or frame_due(t) else None
            if frame is not None or record:
                poses = world.link_poses()
                if frame is not None:
                    frame(t, poses)
                if record:
                    rec["t"].append(np.array(t))
                    rec["poses"].append(poses)
                    rec["q"].append(world.joint_angles())
                    rec["target"].append(q_target.copy())
                    feet_now = world.feet_on_ground()  # still the last step's contacts
                    rec["feet"].append(np.array([world._layout.link_of[f] in feet_now
                                                 for f in foot_of_leg]))
            del tick
        sim_s = time.perf_counter() - t_sim0
    terms_extra = {"sim_time_s": step * dt, "steps": float(step),
                   "mass_kg": robot.mass_kg}
    if status is Status.OK:
        traj = Trajectory.from_arrays(ts, np.array(xy), energy, impulse)
        res: ScoreResult = get_score(the_task.score)(traj)
    elif overlap is not None:
        res = penalized(status, {"overlap_depth_mm": overlap[0], "overlap_pairs": overlap[1]},
                        depth_mm=overlap[0])
    else:
        res = penalized(status, {"unstable_at_s": step * dt},
                        completed=min(1.0, step * dt / the_task.duration_s))
    terms = {**res.terms, **terms_extra}
    recording = None
    if record:
        recording = Recording(np.array(rec["t"]), np.array(rec["poses"]), np.array(rec["q"]),
                              np.array(rec["target"]), np.array(rec["feet"], dtype=bool))
    if reason:
        terms["unstable_code"] = float(_REASONS.index(reason))
    return EvalResult(res.score, res.status, terms, {"setup_s": setup, "sim_s": sim_s}, recording)


_REASONS = ("nan", "flying", "speed", "contacts")


def start_overlap(world: World, s: SimSettings, q_start: Array,
                  q_posture: Array) -> tuple[float, float] | None:
    """The infeasibility check of :attr:`SimSettings.max_start_overlap_mm`, before any step.

    Asks the world (built at ``q_start``, (n_joints,) rad) which collided link pairs
    interpenetrate at its start state and at the controller's posture ``q_posture``
    (the same pose with ``start = "posture"``), and leaves it in its start state.

    Returns:
        None when the check is off or no pair overlaps deeper than the threshold,
        else (deepest overlap mm, number of pairs deeper than the threshold at the
        worse of the two poses).
    """
    limit = s.max_start_overlap_mm
    if limit is None or not math.isfinite(limit):
        return None
    pairs = collision_pairs(world.robot, s.physics)
    poses = [q_start] if np.array_equal(q_start, q_posture) else [q_start, q_posture]
    worst: tuple[float, float] | None = None
    for q in poses:
        found = world.interpenetrations_at(q, pairs, limit)
        if found:
            got = (max(d for _, _, d in found), float(len(found)))
            worst = got if worst is None or got > worst else worst
    return worst


def _instability(pos: Array, v: Array, contact_n: float, s: SimSettings) -> str:
    """Why the base's state at a tick is an explosion ("" if it is not).

    Checked every tick, so on floats: np.hypot and np.linalg.norm (a few µs each) run only
    when |x| + |y| or |vx| + |vy| + |vz|, which bound them, reach half their limit; the
    decision is theirs, as it always was.
    """
    px, py, pz = pos.tolist()
    vx, vy, vz = v.tolist()
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz) and math.isfinite(vx)
            and math.isfinite(vy) and math.isfinite(vz) and math.isfinite(contact_n)):
        return "nan"
    far = 100 * s.max_height_m
    if abs(pz) > s.max_height_m or (abs(px) + abs(py) > 0.5 * far and np.hypot(px, py) > far):
        return "flying"
    if (abs(vx) + abs(vy) + abs(vz) > 0.5 * s.max_speed_m_s
            and float(np.linalg.norm(v)) > s.max_speed_m_s):
        return "speed"
    if contact_n > s.max_contact_n:
        return "contacts"
    return ""
