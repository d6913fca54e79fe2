"""The world's pybullet clients: reused through the pool and without the renderer, bit for
bit as a new client with it (docs/sim-speed.md, World construction)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as pb
import pytest

from components import corpus
from legbots_core.robot import CompiledRobot
from legbots_core.scores import Status
from legbots_core.servo import ServoBank, ServoParams
from legbots_core.sim import steploop, world
from legbots_core.sim.episode import EvalResult, SimSettings, Task, simulate, task
from legbots_core.sim.world import ClientPool, PhysicsSettings, World
from tests.legbots_core.sim.conftest import TOY_GAIT
from tests.legbots_core.sim.test_infeasible import DEEP
from tests.legbots_core.sim.test_steploop import assert_identical

ONE_S = task("walk", 1.0)


def _plain_connect() -> int:
    """A new client as pybullet makes it: the renderer plugin loaded."""
    return int(pb.connect(pb.DIRECT))


@pytest.fixture
def pool(monkeypatch: pytest.MonkeyPatch) -> Iterator[ClientPool]:
    """A pool of this test's own (the process's may hold clients of earlier tests)."""
    mine = ClientPool(keep=2)
    monkeypatch.setattr(world, "CLIENTS", mine)
    yield mine
    mine.clear()


def _runs() -> list[tuple[str, Task, SimSettings, dict[str, float] | None]]:
    """Episodes that leave different things behind in a client: a backlash robot (rotors,
    passive limits, collision filter pairs), one without, an explosion, a crawl with
    self-contacts, an infeasible start (nothing stepped) and the toy."""
    on, off = SimSettings(), SimSettings(physics=PhysicsSettings(backlash=False))
    r13, r01 = corpus.load("r13"), corpus.load("r01")
    return [("r13", ONE_S, on, dict(r13.gait)),
            ("toy", task("walk", 2.0), SimSettings(physics=PhysicsSettings(backlash=False),
                                                   max_speed_m_s=0.005), TOY_GAIT),
            ("r01", ONE_S, off, dict(r01.gait)),
            ("toy", task("walk", 0.5), SimSettings(max_start_overlap_mm=None), DEEP),
            ("toy", task("walk", 0.5), on, DEEP),
            ("r01", ONE_S, on, dict(r01.gait)),
            ("r13", ONE_S, off, dict(r13.gait))]


def _episodes(toy: CompiledRobot) -> list[EvalResult]:
    out = []
    for rid, the_task, s, gait in _runs():
        robot = toy if rid == "toy" else corpus.compile(corpus.load(rid))
        out.append(simulate(robot, gait, the_task, s, record=True))
    return out


def test_a_reused_client_without_the_renderer_simulates_as_a_new_one(
        robot: CompiledRobot, pool: ClientPool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The oracle: every episode in a new client as pybullet makes it (renderer loaded, never
    reused); then the same episodes one after the other in the pool's reused clients."""
    with monkeypatch.context() as mp:
        mp.setattr(world, "CLIENTS", ClientPool(keep=0))
        mp.setattr(world, "_connect", _plain_connect)
        fresh = _episodes(robot)
    reused = _episodes(robot)
    assert pool.idle == 1  # one client served every episode
    statuses = [r.status for r in fresh]
    assert statuses == [Status.OK, Status.UNSTABLE, Status.OK, Status.OK, Status.INFEASIBLE,
                        Status.OK, Status.OK]
    for a, b in zip(fresh, reused, strict=True):
        if a.status is Status.INFEASIBLE:
            assert (a.score, dict(a.terms)) == (b.score, dict(b.terms))
        else:
            assert_identical(a, b)


def test_the_pool_keeps_emptied_clients_up_to_its_size(robot: CompiledRobot,
                                                       pool: ClientPool) -> None:
    with World(robot, PhysicsSettings()) as a, World(robot, PhysicsSettings()) as b, \
            World(robot, PhysicsSettings()) as c:
        ids = {a.loop_ids().client, b.loop_ids().client, c.loop_ids().client}
        assert len(ids) == 3 and pool.idle == 0
    assert pool.idle == 2  # the third was disconnected
    kept = set(pool._idle)
    assert kept < ids
    for cid in kept:
        assert pb.getNumBodies(physicsClientId=cid) == 0  # emptied
    with World(robot, PhysicsSettings()) as w:
        assert w.loop_ids().client in kept
        assert pb.getNumBodies(physicsClientId=w.loop_ids().client) == 2  # ground and robot
    pool.clear()
    assert pool.idle == 0
    for cid in kept:
        assert not pb.isConnected(physicsClientId=cid)


def test_a_client_lost_while_lent_is_not_kept(robot: CompiledRobot, pool: ClientPool) -> None:
    w = World(robot, PhysicsSettings())
    pb.disconnect(physicsClientId=w.loop_ids().client)
    w.close()
    assert pool.idle == 0


def test_a_loop_outliving_its_world_refuses_the_next_world_on_its_client(
        robot: CompiledRobot, pool: ClientPool) -> None:
    """The client id alone cannot tell: the next World gets the same one."""
    with World(robot, PhysicsSettings()) as w:
        ids = w.loop_ids()
        loop = steploop.c_loop(ids, ServoBank(ServoParams(), np.zeros(w.n_joints)), 1e-3)
        assert loop is not None
    with World(robot, PhysicsSettings()) as nxt:
        assert nxt.loop_ids().client == ids.client
        with pytest.raises(steploop.StepLoopError, match="closed"):
            loop.run(1, np.zeros(nxt.n_joints), 0.0)
        with pytest.raises(steploop.StepLoopError, match="closed"):
            loop.replay(np.zeros((1, nxt.n_joints)))
