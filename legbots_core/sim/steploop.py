"""The 1 ms step loop in C, and how it finds pybullet's physics client (docs/sim-speed.md).

:func:`c_loop` returns a :class:`StepLoop` for a world, or None when the C loop cannot
be used (the extension is not built, pybullet's extension lacks a symbol, a check
fails, or ``LEGBOTS_PURE_PYTHON=1``): the episode then runs its Python loop, which
computes the same numbers.

The C loop calls Bullet's C client API (the ``b3*`` functions pybullet's extension
exports) with the client handle pybullet holds for the world's client id. The handles
live in pybullet.c's static table ``sPhysicsClients1``: not exported, but named in the
extension's ELF symbol table, so its address is the extension's load base plus the
symbol's value. This module reads that value from the file (ELF64 ``.symtab``; no
dependency), and the C side checks the load base on an exported symbol before trusting
it. Each world is then verified before its first step: the handle is set and takes
commands, and the C API's counts of bodies and of the robot's joints are pybullet's.
"""

from __future__ import annotations

import functools
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

from legbots_core.errors import LegbotsError
from legbots_core.servo import ServoBank

try:
    from legbots_core.sim import _steploop
except ImportError:  # not built: the Python loop
    _steploop = None  # type: ignore[assignment]

PURE_PYTHON_ENV = "LEGBOTS_PURE_PYTHON"
"""Set to 1 to force the Python loop (tests compare both)."""

CLIENT_TABLE = "sPhysicsClients1"
"""pybullet.c's static array of client handles, indexed by physicsClientId."""
PROBE = "PyInit_pybullet"
"""An exported symbol of pybullet's extension: its address checks the load base."""


class StepLoopError(LegbotsError):
    """The C loop failed after the episode's first step (no fallback is possible then)."""


def elf_symbols(path: str, names: Sequence[str]) -> dict[str, tuple[int, int]]:
    """(value, size) of the named symbols in an ELF64 little-endian file's ``.symtab``.

    Args:
        path: the shared object.
        names: symbol names to look up.

    Returns:
        The found ones (a stripped file has no ``.symtab``: an empty dict).

    Raises:
        OSError: the file cannot be read.
        ValueError: the file is not ELF64 little-endian.
    """
    with open(path, "rb") as f:
        data = f.read()
    if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
        raise ValueError(f"{path} is not an ELF64 little-endian file")
    (shoff,) = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize)
                for i in range(shnum)]
    wanted, found = set(names), {}
    for sh in sections:
        if sh[1] != 2:  # SHT_SYMTAB
            continue
        offset, size, link, entsize = sh[4], sh[5], sh[6], sh[9]
        str_off = sections[link][4]
        for k in range(size // entsize):
            name_off, _info, _other, _shndx, value, sym_size = struct.unpack_from(
                "<IBBHQQ", data, offset + k * entsize)
            end = data.index(b"\0", str_off + name_off)
            name = data[str_off + name_off:end].decode("ascii", "replace")
            if name in wanted:
                found[name] = (value, sym_size)
    return found


@functools.lru_cache(maxsize=1)
def bind(pybullet_path: str) -> str:
    """Bind the C loop to pybullet's loaded extension, once per process.

    Returns:
        "" when bound, else why not (the Python loop is used then).
    """
    if _steploop is None:
        return "the C extension legbots_core.sim._steploop is not built"
    try:
        syms = elf_symbols(pybullet_path, [CLIENT_TABLE, PROBE])
    except (OSError, ValueError) as e:
        return f"cannot read pybullet's symbols: {e}"
    if CLIENT_TABLE not in syms or PROBE not in syms:
        return f"pybullet's extension does not name {CLIENT_TABLE} and {PROBE}"
    table, table_bytes = syms[CLIENT_TABLE]
    try:
        _steploop.bind(pybullet_path, table, table_bytes, PROBE, syms[PROBE][0])
    except _steploop.LoopError as e:
        return str(e)
    return ""


class WorldLease:
    """Whether a World still holds its client (its ``close`` clears ``open``).

    A closed World's client is emptied and given to the next World of the process
    (legbots_core.sim.world.ClientPool), under the same client id, so the id alone cannot
    tell a loop that its world is gone: the lease does.
    """

    __slots__ = ("open",)

    def __init__(self) -> None:
        self.open = True


@dataclass(frozen=True)
class WorldIds:
    """What the C loop needs of a world (:meth:`World.loop_ids` gives it).

    Attributes:
        pybullet_path: the file of pybullet's loaded extension.
        client: the pybullet client id.
        body: the robot's body id.
        joints: Bullet joint index of each actuated joint (the servos' order).
        u_indices: each actuated joint's velocity index (getJointInfo's uIndex).
        feet: Bullet link indices of the feet.
        n_bodies: pybullet's count of bodies in the client.
        n_body_joints: pybullet's count of the robot's joints.
        lease: open while the world holds the client.
    """

    pybullet_path: str
    client: int
    body: int
    joints: tuple[int, ...]
    u_indices: tuple[int, ...]
    feet: tuple[int, ...]
    n_bodies: int
    n_body_joints: int
    lease: WorldLease = field(default_factory=WorldLease, compare=False, repr=False)


class StepLoop:
    """The C loop bound to one world and one servo bank (made by :func:`c_loop`).

    Args:
        loop: the extension's loop object.
        servo: the bank whose state arrays the loop updates in place.
    """

    def __init__(self, loop: _steploop.Loop, servo: ServoBank,
                 lease: WorldLease | None = None) -> None:
        self._loop = loop
        self._lease = lease or WorldLease()
        self._omega, self._prev, self._abs_sum = servo.state_arrays()

    def run(self, n_steps: int, q_target: object, c_impulse: float) -> tuple[float, float, float]:
        """``n_steps`` 1 ms steps at fixed joint targets, as the episode's Python loop takes them.

        Args:
            n_steps: steps (one controller tick).
            q_target: (n_joints,) float64 contiguous joint targets, rad.
            c_impulse: the contact impulse so far, N·s.

        Returns:
            (contact impulse after the steps N·s, last step's self-collision normal-force
            sum N, last step's ground normal-force sum of non-foot links N).

        Raises:
            StepLoopError: the world was closed, or Bullet answered unexpectedly (the world
                is then mid-step).
        """
        self._check_open()
        try:
            return self._loop.run(n_steps, q_target, self._omega, self._prev, self._abs_sum,
                                  c_impulse)
        except _steploop.LoopError as e:
            raise StepLoopError(f"the C step loop failed: {e}") from e

    def replay(self, torques: object) -> None:
        """Apply each row of a contiguous (k, n_joints) float64 array and step (benchmarks)."""
        self._check_open()
        try:
            self._loop.replay(torques)
        except _steploop.LoopError as e:
            raise StepLoopError(f"the C step loop failed: {e}") from e

    def _check_open(self) -> None:
        if not self._lease.open:
            raise StepLoopError("the C step loop's world is closed (its client is not connected"
                                " to it any more)")


def verify(ids: WorldIds) -> str:
    """Check that the C API sees the world pybullet sees: "" if so, else why not."""
    try:
        n_bodies, n_joints = _steploop.counts(ids.client, ids.body)
    except _steploop.LoopError as e:
        return str(e)
    if (n_bodies, n_joints) != (ids.n_bodies, ids.n_body_joints):
        return (f"client {ids.client}: the C API counts {n_bodies} bodies and {n_joints} joints,"
                f" pybullet {ids.n_bodies} and {ids.n_body_joints}")
    return ""


def python_reason(ids: WorldIds) -> str:
    """Why a world's episode would run the Python loop ("" if it can run the C loop)."""
    if os.environ.get(PURE_PYTHON_ENV, "") == "1":
        return f"{PURE_PYTHON_ENV}=1"
    return bind(ids.pybullet_path) or verify(ids)


def c_loop(ids: WorldIds, servo: ServoBank, dt_s: float) -> StepLoop | None:
    """The C loop for a world, or None for the Python loop (see the module docstring).

    Args:
        ids: the world's ids.
        servo: the episode's servo bank (its state is updated in place).
        dt_s: the physics step, s (the impulse's Δt).
    """
    if python_reason(ids):
        return None
    c = servo.constants()
    try:
        loop = _steploop.Loop(ids.client, ids.body, list(ids.joints), list(ids.u_indices),
                              list(ids.feet), dt_s, c["keep"], c["fresh"], c["gain"], c["wmax"],
                              c["wmin"], c["slope"], c["tmax"], c["kd"],
                              servo.params.brake_on_torque)
    except (_steploop.LoopError, ValueError):
        return None
    return StepLoop(loop, servo, ids.lease)
