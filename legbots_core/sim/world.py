"""A PyBullet world holding one compiled robot (pybullet's only home in legbots).

Built from the compiled robot's own data, not from a URDF round trip: one
multibody whose links carry the voxel mass properties (COM and principal axes
in the inertial frame, the principal moments set with ``localInertiaDiagonal``,
since createMultiBody would otherwise derive inertia from the shapes) and the
retracted collision primitives. The traps of docs/ecosystem.md §6 are handled here:
default velocity motors are disabled, body and joint damping are zero, the step
is 1 ms with one substep, and Bullet multiplies the two bodies' friction
coefficients, so the ground gets 1.0 and the robot the effective value.

Backlash (optional): each actuated joint becomes a **rotor** link (no shape,
the servo's reflected inertia about the axis) driven by the servo torque, and a
coaxial passive joint with limits ±play/2 to the real link. The servo measures
the rotor angle, as the paper's motor measured its own hinge.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from legbots_core.geometry.collision import CollisionShape
from legbots_core.geometry.massprops import MM
from legbots_core.ranges import check_ranges, ranged
from legbots_core.robot.model import CompiledRobot, Link, matrix
from legbots_core.sim.steploop import WorldIds, WorldLease


@contextlib.contextmanager
def _quiet_stdio() -> Iterator[None]:
    """File descriptors 1 and 2 on /dev/null for the block, C's buffers flushed there.

    pybullet's C code prints ``pybullet build time: ...`` with printf (on stdout or
    stderr, depending on the build) when the module loads and when a client connects:
    in the middle of a command's output, its ``--json`` or its one-line errors.
    Python's own streams are flushed first, so nothing of theirs is lost.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no standard streams at all: nothing to keep clean
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            try:
                yield
            finally:
                _LIBC.fflush(None)
    finally:
        for fd, copy in zip((1, 2), saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)


_LIBC = ctypes.CDLL(None)

with _quiet_stdio():
    import pybullet as pb

RENDERER_PLUGIN = "tinyRendererPlugin"
"""pybullet's built-in software renderer, loaded into every client (docs/sim-speed.md).

It only serves getCameraImage, which legbots never calls (the viewer draws the link poses),
yet it builds a tessellated visual mesh for every cylinder and sphere of a body that has
no visual shape, and a textured checkerboard for the ground plane: half of a World's
construction. It takes no part in the physics, so each client unloads it."""


def _connect() -> int:
    """A new DIRECT client without the renderer plugin."""
    with _quiet_stdio():  # pybullet prints its build time on every connect
        c: int = pb.connect(pb.DIRECT)
    plugin = pb.loadPlugin(RENDERER_PLUGIN, physicsClientId=c)  # the loaded one's id
    if plugin >= 0:
        pb.unloadPlugin(plugin, physicsClientId=c)
    return c


class ClientPool:
    """The idle pybullet clients of this process, emptied and ready for the next World.

    Connecting a DIRECT client costs more than building a robot in it (5-20 ms on 2 cores),
    and an evaluator builds one World per evaluation. A closed World's client is emptied
    by ``resetSimulation`` (Bullet deletes its dynamics world and creates an empty one: no
    body, shape, constraint or collision filter survives) and kept here for the next, up to
    ``keep`` of them; the World sets every engine parameter it relies on each time, so a
    reused client simulates bit for bit as a new one (tests/legbots_core/sim/test_world.py).
    A forked child drops its parent's idle clients rather than share them.
    """

    def __init__(self, keep: int = 2) -> None:
        self.keep = keep
        self._idle: list[int] = []
        self._pid = os.getpid()
        self._lock = threading.Lock()

    def take(self) -> int:
        """An idle client, or a new one."""
        with self._lock:
            if self._pid != os.getpid():
                self._idle, self._pid = [], os.getpid()
            if self._idle:
                return self._idle.pop()
        return _connect()

    def give(self, c: int) -> None:
        """Take back a client its World is done with: emptied and kept, or disconnected."""
        try:
            pb.resetSimulation(physicsClientId=c)
        except pb.error:  # no longer connected: nothing to keep
            return
        with self._lock:
            if self._pid == os.getpid() and len(self._idle) < self.keep:
                self._idle.append(c)
                return
        pb.disconnect(physicsClientId=c)

    def clear(self) -> None:
        """Disconnect every idle client."""
        with self._lock:
            idle, self._idle = self._idle, []
        for c in idle:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=c)

    @property
    def idle(self) -> int:
        """Clients kept for the next World."""
        return len(self._idle)


CLIENTS = ClientPool()
"""The process's pool (World takes its client from it and gives it back on close)."""


Array = NDArray[np.float64]


REFLECTED_INERTIA_KGM2 = 1.0e-4
"""XL-320 rotor inertia reflected through its 238:1 gear train (≈2e-9 kg·m² × 238²).

docs/ecosystem.md §6 measured that a torque-driven rotor needs at least ~1e-4 kg·m²
to stay stable at 1 ms; this is also the right order for the real servo."""
JOINT_LIMIT_FORCE_NM = 50.0
"""Largest torque the backlash limits may apply, N·m (100× the stall torque: a hard stop)."""
ROTOR_MASS_KG = 1e-5
"""Rotor link mass, kg: negligible (0.08 % of a 12-servo robot), it only carries the inertia."""


@dataclass(frozen=True)
class PhysicsSettings:
    """Physics settings of one simulation (docs/facts.md, Physics).

    Attributes:
        dt_s: time step, s (one substep).
        gravity_m_s2: gravity magnitude, m/s².
        friction: effective foot-ground friction coefficient.
        solver_iterations: Bullet's constraint solver iterations.
        clearance_mm: height of the robot's lowest point at the start, mm.
        self_collision: robot parts collide with each other.
        parent_child_collision: with ``self_collision``, the two links of a joint
            collide too. Off by default, unlike the paper's implementation: a
            servo's body and the bracket clamped on its horns share the joint by
            construction (their plain collision boxes overlap by a few mm in
            several components), and the joint itself already holds them
            together. Every other pair collides (see :func:`collision_pairs`).
        backlash: simulate free play at every joint.
        backlash_rad: total free play about each motor axis, rad.
        rotor_inertia_kgm2: reflected rotor inertia with backlash on.
        fixed_base: hold the base still in the air (bench tests of the legs).
    """

    dt_s: float = ranged(1e-3, 0.0, 0.01, low_open=True)
    gravity_m_s2: float = ranged(9.81, 0.0, 100.0)
    friction: float = ranged(0.5, 0.0, 10.0)
    solver_iterations: int = ranged(50, 1, 10_000)
    clearance_mm: float = ranged(10.0, 0.0, 1000.0)
    self_collision: bool = True
    parent_child_collision: bool = False
    backlash: bool = True
    backlash_rad: float = ranged(0.04, 0.0, 0.5, low_open=True)
    rotor_inertia_kgm2: float = ranged(REFLECTED_INERTIA_KGM2, 0.0, 1.0, low_open=True)
    fixed_base: bool = False

    def __post_init__(self) -> None:
        check_ranges(self, "physics setting")  # the bounds the experiment files are held to


def quaternion_xyzw(rot: Array) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    m = rot
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    n = math.sqrt(sum(v * v for v in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def lowest_point_mm(shapes: list[tuple[CollisionShape, Array]]) -> float:
    """Lowest z of collision shapes, each given with its (4, 4) world pose (mm)."""
    low = math.inf
    for shape, pose in shapes:
        m = pose @ shape.matrix
        c, r = m[:3, 3], m[:3, :3]
        a, b, h = shape.size_mm
        if shape.kind == "box":
            ext = 0.5 * (abs(r[2, 0]) * a + abs(r[2, 1]) * b + abs(r[2, 2]) * h)
        elif shape.kind == "cylinder":
            az = abs(r[2, 2])
            ext = 0.5 * b * az + a * math.sqrt(max(0.0, 1.0 - az * az))
        else:
            ext = a
        low = min(low, float(c[2]) - ext)
    return low


def collision_pairs(robot: CompiledRobot, settings: PhysicsSettings) -> list[tuple[int, int]]:
    """Robot link pairs (a < b) whose contacts the simulation resolves.

    Every pair of links, less the two links of each joint unless
    ``settings.parent_child_collision``; none without ``settings.self_collision``.
    """
    if not settings.self_collision:
        return []
    joined = set() if settings.parent_child_collision else \
        {(min(j.parent, j.child), max(j.parent, j.child)) for j in robot.joints}
    n = len(robot.links)
    return [(a, b) for a in range(n) for b in range(a + 1, n) if (a, b) not in joined]


def _shape_array(client: int, shapes: tuple[CollisionShape, ...]) -> int:
    if not shapes:
        return -1
    types, half, radii, lengths, pos, orn = [], [], [], [], [], []
    for s in shapes:
        m = s.matrix
        a, b, c = s.size_mm
        if s.kind == "box":
            types.append(pb.GEOM_BOX)
            half.append([0.5 * a * MM, 0.5 * b * MM, 0.5 * c * MM])
            radii.append(0.0)
            lengths.append(0.0)
        elif s.kind == "cylinder":
            types.append(pb.GEOM_CYLINDER)
            half.append([0.0, 0.0, 0.0])
            radii.append(a * MM)
            lengths.append(b * MM)
        else:
            types.append(pb.GEOM_SPHERE)
            half.append([0.0, 0.0, 0.0])
            radii.append(a * MM)
            lengths.append(0.0)
        pos.append((m[:3, 3] * MM).tolist())
        orn.append(list(quaternion_xyzw(m[:3, :3])))
    idx: int = pb.createCollisionShapeArray(
        shapeTypes=types, halfExtents=half, radii=radii, lengths=lengths,
        collisionFramePositions=pos, collisionFrameOrientations=orn, physicsClientId=client)
    return idx


def _inertial(link: Link) -> tuple[list[float], tuple[float, ...], list[float]]:
    """COM (m), principal-frame quaternion and principal moments of a link."""
    moments, axes = link.mass.principal()
    return link.mass.com.tolist(), quaternion_xyzw(axes), np.maximum(moments, 1e-12).tolist()


def _depth_first(robot: CompiledRobot) -> list[int]:
    """Joint indices in depth-first order from the base (children in index order)."""
    children: dict[int, list[int]] = {}
    for k, j in enumerate(robot.joints):
        children.setdefault(j.parent, []).append(k)
    out: list[int] = []
    stack = list(reversed(children.get(0, [])))
    while stack:
        k = stack.pop()
        out.append(k)
        stack.extend(reversed(children.get(robot.joints[k].child, [])))
    return out


@dataclass
class _Layout:
    """Bullet link indices of the robot's links and joints."""

    link_of: list[int] = field(default_factory=list)    # robot link -> bullet link (-1 base)
    actuated: list[int] = field(default_factory=list)   # robot joint -> bullet joint driven
    passive: list[int] = field(default_factory=list)    # bullet joints with play (backlash)


class World:
    """One PyBullet client (DIRECT) with a ground plane and the robot.

    Args:
        robot: the compiled robot.
        settings: physics settings.
        q0: (n_joints,) initial joint angles, rad (zero pose by default).

    Attributes:
        robot: the compiled robot.
        settings: the physics settings.
        body: Bullet id of the robot.
        n_joints: actuated joints.
    """

    def __init__(self, robot: CompiledRobot, settings: PhysicsSettings,
                 q0: Array | None = None) -> None:
        self.robot, self.settings = robot, settings
        self.n_joints = len(robot.joints)
        self._q0 = np.zeros(self.n_joints) if q0 is None else np.asarray(q0, dtype=np.float64)
        self._c: int = CLIENTS.take()
        self._lease = WorldLease()
        try:
            self._build(self._q0)
        except BaseException:
            self.close()
            raise

    # ---- construction ----------------------------------------------------------------
    def _build(self, q0: Array) -> None:
        c, s, robot = self._c, self.settings, self.robot
        pb.setPhysicsEngineParameter(fixedTimeStep=s.dt_s, numSubSteps=0,
                                     numSolverIterations=s.solver_iterations,
                                     deterministicOverlappingPairs=1, physicsClientId=c)
        pb.setGravity(0, 0, -s.gravity_m_s2, physicsClientId=c)
        plane_shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.plane: int = pb.createMultiBody(0, plane_shape, physicsClientId=c)
        pb.changeDynamics(self.plane, -1, lateralFriction=1.0, restitution=0.0,
                          spinningFriction=0.0, rollingFriction=0.0, physicsClientId=c)

        layout = _Layout(link_of=[-1] * len(robot.links))
        masses, shapes, positions, orientations = [], [], [], []
        com_pos, com_orn, parents, types, axes, inertias = [], [], [], [], [], []

        def add(mass: float, shape: int, pos: list[float], orn: tuple[float, ...],
                inertial: tuple[list[float], tuple[float, ...], list[float]], parent: int) -> int:
            masses.append(mass)
            shapes.append(shape)
            positions.append(pos)
            orientations.append(list(orn))
            com_pos.append(inertial[0])
            com_orn.append(list(inertial[1]))
            inertias.append(inertial[2])
            parents.append(parent + 1)  # createMultiBody: 0 = base, k + 1 = link k
            types.append(pb.JOINT_REVOLUTE)
            axes.append([0.0, 0.0, 1.0])
            return len(masses) - 1

        ident = (0.0, 0.0, 0.0, 1.0)
        ir = s.rotor_inertia_kgm2
        # createMultiBody reorders links depth first; create them in that order so that the
        # indices given to changeDynamics and the joint calls mean what they say.
        order = _depth_first(robot)
        layout.actuated = [0] * len(robot.joints)
        for ji in order:
            j = robot.joints[ji]
            link = robot.links[j.child]
            o = matrix(j.origin_mm)
            parent = layout.link_of[j.parent]
            pos, orn = (o[:3, 3] * MM).tolist(), quaternion_xyzw(o[:3, :3])
            if s.backlash:
                rotor = add(ROTOR_MASS_KG, -1, pos, orn, ([0.0, 0.0, 0.0], ident, [1e-9, 1e-9, ir]),
                            parent)
                layout.actuated[ji] = rotor
                real = add(link.mass.mass_kg, _shape_array(c, link.collisions), [0.0, 0.0, 0.0],
                           ident, _inertial(link), rotor)
                layout.passive.append(real)
            else:
                real = add(link.mass.mass_kg, _shape_array(c, link.collisions), pos, orn,
                           _inertial(link), parent)
                layout.actuated[ji] = real
            layout.link_of[j.child] = real

        base = robot.links[0]
        b_com, b_orn, b_inertia = _inertial(base)
        poses = robot.link_poses(q0)
        low = lowest_point_mm([(sh, poses[i]) for i, link in enumerate(robot.links)
                               for sh in link.collisions])
        flags = 0
        if s.self_collision:
            # Bullet skips a link's parent unless told to include it (INCLUDE_PARENT).
            flags = pb.URDF_USE_SELF_COLLISION | (
                pb.URDF_USE_SELF_COLLISION_INCLUDE_PARENT if s.parent_child_collision
                else pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT)
        lift_mm = s.clearance_mm - low + (300.0 if s.fixed_base else 0.0)
        self.body: int = pb.createMultiBody(
            baseMass=0.0 if s.fixed_base else base.mass.mass_kg,
            baseCollisionShapeIndex=_shape_array(c, base.collisions),
            baseVisualShapeIndex=-1, basePosition=[0.0, 0.0, lift_mm * MM],
            baseOrientation=list(ident), baseInertialFramePosition=b_com,
            baseInertialFrameOrientation=list(b_orn), linkMasses=masses,
            linkCollisionShapeIndices=shapes, linkVisualShapeIndices=[-1] * len(masses),
            linkPositions=positions, linkOrientations=orientations,
            linkInertialFramePositions=com_pos, linkInertialFrameOrientations=com_orn,
            linkParentIndices=parents, linkJointTypes=types, linkJointAxis=axes,
            flags=flags, physicsClientId=c)
        b = self.body
        self._base_inv = pb.invertTransform(b_com, b_orn)
        pb.changeDynamics(b, -1, localInertiaDiagonal=b_inertia, linearDamping=0.0,
                          angularDamping=0.0, lateralFriction=s.friction, restitution=0.0,
                          spinningFriction=0.0, rollingFriction=0.0, physicsClientId=c)
        for k in range(len(masses)):
            pb.changeDynamics(b, k, localInertiaDiagonal=inertias[k], jointDamping=0.0,
                              lateralFriction=s.friction, restitution=0.0, spinningFriction=0.0,
                              rollingFriction=0.0, physicsClientId=c)
        for k in layout.passive:
            half = 0.5 * s.backlash_rad
            pb.changeDynamics(b, k, jointLowerLimit=-half, jointUpperLimit=half,
                              jointLimitForce=JOINT_LIMIT_FORCE_NM, physicsClientId=c)
        if s.backlash and s.self_collision and not s.parent_child_collision:
            # The real link's Bullet parent is its rotor: exclude the robot's parent link too.
            for j in robot.joints:
                pb.setCollisionFilterPair(b, b, layout.link_of[j.parent], layout.link_of[j.child],
                                          0, physicsClientId=c)
        every = list(range(len(masses)))
        pb.setJointMotorControlArray(b, every, pb.VELOCITY_CONTROL, forces=[0.0] * len(every),
                                     physicsClientId=c)
        for k, q in zip(layout.actuated, q0, strict=True):
            pb.resetJointState(b, k, float(q), physicsClientId=c)
        self._layout = layout
        self._actuated = layout.actuated
        self._real_links = [layout.link_of[i] for i in range(1, len(robot.links))]
        self.foot_links = frozenset(layout.link_of[t.link] for t in robot.tips)

    # ---- stepping --------------------------------------------------------------------
    def loop_ids(self) -> WorldIds:
        """The ids the C step loop needs (legbots_core.sim.steploop), with pybullet's own
        counts of bodies and joints for its verification."""
        c, b = self._c, self.body
        return WorldIds(
            pybullet_path=str(pb.__file__), client=c, body=b, joints=tuple(self._actuated),
            u_indices=tuple(int(pb.getJointInfo(b, j, physicsClientId=c)[4])
                            for j in self._actuated),
            feet=tuple(sorted(self.foot_links)), n_bodies=int(pb.getNumBodies(physicsClientId=c)),
            n_body_joints=int(pb.getNumJoints(b, physicsClientId=c)), lease=self._lease)

    def joint_angles(self) -> Array:
        """(n_joints,) actuated joint angles, rad (rotor angles with backlash)."""
        states = pb.getJointStates(self.body, self._actuated, physicsClientId=self._c)
        return np.array([st[0] for st in states], dtype=np.float64)

    def play_angles(self) -> Array:
        """(n_joints,) backlash play angles, rad (empty without backlash)."""
        if not self._layout.passive:
            return np.zeros(0)
        states = pb.getJointStates(self.body, self._layout.passive, physicsClientId=self._c)
        return np.array([st[0] for st in states])

    def apply_torques(self, tau: Array) -> None:
        """Joint torques (N·m) for the next step only (TORQUE_CONTROL lasts one step)."""
        pb.setJointMotorControlArray(self.body, self._actuated, pb.TORQUE_CONTROL,
                                     forces=tau.tolist(), physicsClientId=self._c)

    def step(self) -> None:
        """Advance one time step."""
        pb.stepSimulation(physicsClientId=self._c)

    def base_pose(self) -> tuple[Array, Array]:
        """Base link frame: position (3,) in m and quaternion (x, y, z, w).

        Bullet reports the base's inertial (COM) frame; the link frame is that
        frame times the inverse of the base's inertial offset.
        """
        pos, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self._c)
        p, q = pb.multiplyTransforms(pos, orn, self._base_inv[0], self._base_inv[1])
        return np.asarray(p), np.asarray(q)

    def link_poses(self) -> Array:
        """(n_links, 7) world pose of every robot link frame: x, y, z (m), qx, qy, qz, qw."""
        pos, orn = self.base_pose()
        out = [(*pos, *orn)]
        for st in pb.getLinkStates(self.body, self._real_links, computeForwardKinematics=1,
                                   physicsClientId=self._c):
            out.append((*st[4], *st[5]))
        return np.asarray(out, dtype=np.float64)

    def feet_on_ground(self) -> frozenset[int]:
        """The foot links touching the ground in the last step."""
        feet = self.foot_links
        return frozenset(cp[3] for cp in pb.getContactPoints(bodyA=self.body, bodyB=self.plane,
                                                              physicsClientId=self._c)
                         if cp[3] in feet)

    def contact_normals(self) -> tuple[float, float]:
        """Contacts of the last step: (sum of normal forces of self-collisions, sum of
        normal forces of ground contacts by non-foot links), N (the per-step read of an
        episode: no tuple or set built per contact)."""
        self_n = ground_n = 0.0
        body, feet = self.body, self.foot_links
        for cp in pb.getContactPoints(bodyA=body, physicsClientId=self._c):
            if cp[2] == body:
                self_n += cp[9]
            elif cp[3] not in feet:
                ground_n += cp[9]
        return self_n, ground_n

    def ground_forces(self) -> tuple[float, dict[int, float]]:
        """Sum of ground normal forces (N), and per robot link index."""
        per: dict[int, float] = {}
        robot_link = {bl: i for i, bl in enumerate(self._layout.link_of)}
        for cp in pb.getContactPoints(bodyA=self.body, bodyB=self.plane, physicsClientId=self._c):
            i = robot_link.get(cp[3], -2)
            per[i] = per.get(i, 0.0) + cp[9]
        return sum(per.values()), per

    def ground_contact_forces(self) -> tuple[float, Array]:
        """Ground contacts of the last step: normal-force sum (N), friction-force sum (3,) N."""
        normal, friction = 0.0, np.zeros(3)
        for cp in pb.getContactPoints(bodyA=self.body, bodyB=self.plane, physicsClientId=self._c):
            normal += cp[9]
            friction += cp[10] * np.asarray(cp[11]) + cp[12] * np.asarray(cp[13])
        return normal, friction

    def interpenetrations(self, pairs: list[tuple[int, int]],
                          min_depth_mm: float = 0.0) -> list[tuple[int, int, float]]:
        """Link pairs whose collision shapes overlap now (no step taken).

        Asks Bullet's own narrow phase (``getClosestPoints`` with zero distance) on the
        shapes the simulation collides, whatever the collision filters say.

        Args:
            pairs: (robot link index, robot link index) pairs to test.
            min_depth_mm: report only overlaps deeper than this, mm.

        Returns:
            (link a, link b, depth mm) for each overlapping pair, in the order given.
        """
        out = []
        for a, b in pairs:
            pts = pb.getClosestPoints(self.body, self.body, 0.0, self._layout.link_of[a],
                                      self._layout.link_of[b], physicsClientId=self._c)
            depth_mm = -min((pt[8] for pt in pts), default=0.0) / MM
            if depth_mm > min_depth_mm:
                out.append((a, b, depth_mm))
        return out

    def interpenetrations_at(self, q_rad: Array, pairs: list[tuple[int, int]],
                             min_depth_mm: float = 0.0) -> list[tuple[int, int, float]]:
        """:meth:`interpenetrations` with the joints at ``q_rad``, then the start state again.

        For a check before the first step: the joints are set to ``q_rad`` (n_joints,),
        rad, the pairs queried, and every joint put back to the angles the world was
        built with, at rest (backlash play at 0, as built). The base does not move.
        Nothing is stepped, and Bullet keeps no state from closest-point queries, so
        an episode stepped afterwards is the one it would have been without the check.
        """
        self._set_joints(np.asarray(q_rad, dtype=np.float64))
        try:
            return self.interpenetrations(pairs, min_depth_mm)
        finally:
            self._set_joints(self._q0)

    def _set_joints(self, q_rad: Array) -> None:
        c, b = self._c, self.body
        for k, q in zip(self._actuated, q_rad, strict=True):
            pb.resetJointState(b, k, float(q), 0.0, physicsClientId=c)
        for k in self._layout.passive:
            pb.resetJointState(b, k, 0.0, 0.0, physicsClientId=c)

    def base_velocity(self) -> tuple[Array, Array]:
        """Base linear (m/s) and angular (rad/s) velocity."""
        v, w = pb.getBaseVelocity(self.body, physicsClientId=self._c)
        return np.asarray(v), np.asarray(w)

    def push_base(self, velocity_m_s: tuple[float, float, float]) -> None:
        """Set the base's linear velocity (for tests such as the sliding friction test)."""
        pb.resetBaseVelocity(self.body, linearVelocity=list(velocity_m_s),
                             physicsClientId=self._c)

    def close(self) -> None:
        """Give the client back to the process's pool, emptied (idempotent; see ClientPool)."""
        if self._c >= 0:
            self._lease.open = False
            c, self._c = self._c, -1
            CLIENTS.give(c)

    def __enter__(self) -> World:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
