"""The shipped corpus: every robot against docs/facts.md, its parameter box, its geometry and URDF.

Robots compile once per module (1 mm voxels at defaults, 2 mm at the corners of
the parameter box, which only checks that they compile and stay physical).
Regenerate the golden table after an intended geometry change with
``.venv/bin/python -m tests.components.test_corpus``.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from components import REGISTRY, corpus
from legbots_core.geometry import csg
from legbots_core.robot import CompiledRobot, assembled_csg
from legbots_core.robot import kinematics as kin
from legbots_core.robot.urdf import write_urdf
from legbots_core.scores import Status
from legbots_core.sim.episode import simulate, task
from legbots_core.sim.selfcheck import self_check
from legbots_core.solid import CompileSettings
from tests.legbots_core.robot.test_urdf import check_round_trip

GOLDEN = Path(__file__).parent / "data" / "corpus_golden.json"

CORPUS_TABLE = {  # id: (legs, DOF), docs/facts.md "The corpus"
    "r01": (4, 12), "r02": (4, 12), "r03": (4, 8), "r04": (6, 18), "r05": (5, 15),
    "r06": (4, 12), "r07": (4, 12), "r08": (4, 12), "r09": (4, 12), "r10": (4, 12),
    "r11": (4, 12), "r12": (4, 12), "r13": (6, 18), "r14": (4, 12), "r15": (8, 24),
    "r16": (6, 18), "r17": (4, 8), "r18": (6, 12), "r19": (6, 18), "r20": (4, 12),
    "r21": (4, 12), "r22": (4, 12),
}
IDS = corpus.ids()
COARSE = CompileSettings(voxel_pitch_mm=2.0)


@functools.cache
def compiled(rid: str) -> CompiledRobot:
    return corpus.compile(rid)


def test_every_shipped_robot_is_in_facts():
    assert IDS and set(IDS) <= set(CORPUS_TABLE)


@pytest.mark.parametrize("rid", IDS)
def test_leg_and_servo_counts_match_facts(rid):
    r = compiled(rid)
    legs, dof = CORPUS_TABLE[rid]
    assert len(r.legs) == len(r.tips) == legs
    assert len(r.joints) == dof
    assert corpus.counts(corpus.load(rid)) == (legs, dof)
    servos = sum(1 for link in r.links for v in link.visuals if v.sku == "Robotis XL-320")
    assert servos == dof


@pytest.mark.parametrize("corner", ["min", "max"])
@pytest.mark.parametrize("rid", IDS)
def test_compiles_at_the_corners_of_its_parameter_box(rid, corner):
    spec = corpus.load(rid)
    values = spec.corners()[0 if corner == "min" else 1]
    r = corpus.compile(spec, values, COARSE)
    assert dict(r.params) == pytest.approx(values)
    assert (len(r.legs), len(r.joints)) == CORPUS_TABLE[rid]
    assert all(link.mass.is_physical() for link in r.links)


@pytest.mark.parametrize("rid", IDS)
def test_tip_fk_at_zero_pose_equals_the_assembled_tip_markers(rid):
    r = compiled(rid)
    tree = assembled_csg(corpus.load(rid), REGISTRY)
    markers = np.array([m.position_mm for m in csg.markers(tree) if m.kind == "tip"])
    fk = r.tip_positions()
    assert markers.shape == fk.shape
    for leg in r.legs:
        ch = kin.leg_chain(r, r.legs.index(leg))
        p = kin.fk(ch, np.zeros(ch.dof))
        assert np.min(np.linalg.norm(markers - p, axis=1)) < 1e-3  # 1e-6 m


@pytest.mark.parametrize("rid", IDS)
def test_legs_are_counter_clockwise_from_front_left(rid):
    r = compiled(rid)
    tips = r.tip_positions()
    angles = [leg.angle_rad for leg in r.legs]
    assert angles == sorted(angles) and len(set(np.round(angles, 6))) == len(angles)
    assert 0 < angles[0] and angles[-1] <= 2 * math.pi
    for leg in r.legs:
        measured = math.atan2(tips[leg.tip, 1], tips[leg.tip, 0])
        assert math.cos(measured - leg.angle_rad) == pytest.approx(1.0, abs=1e-12)
    # Leg 1 is the front-left leg: on the left (+Y), and the most forward of the legs
    # there (r09's hips turn its legs sideways into a pinwheel: its leg 1 is 15 mm
    # behind the body's centre, its other left leg 135 mm).
    left = [tips[leg.tip, :2] for leg in r.legs if tips[leg.tip, 1] > 0]
    x, y = tips[r.legs[0].tip, :2]
    assert y > 0 and x == max(p[0] for p in left), "leg 1 is the front-left leg"
    for leg in r.legs:
        assert r.joints[leg.joints[0]].parent == 0
        assert r.joints[leg.joints[-1]].child == r.tips[leg.tip].link


@pytest.mark.parametrize("rid", IDS)
def test_urdf_round_trip_in_pybullet(rid, tmp_path):
    r = compiled(rid)
    check_round_trip(r, write_urdf(r, tmp_path))


@pytest.mark.parametrize("rid", IDS)
def test_fast_ik_agrees_with_the_reference(rid):
    """DLS reaches sampled targets; the converged stochastic reference lands within 0.5 mm."""
    r = compiled(rid)
    rng = np.random.default_rng(int(rid[1:]))
    ch = kin.leg_chain(r, 0)
    q_true, targets = kin.sample_workspace(ch, 4, rng)
    for qt, t in zip(q_true, targets, strict=True):
        start = ch.clamp(qt + rng.uniform(-0.2, 0.2, ch.dof))
        q_ref = kin.ik_stochastic(ch, t, start, np.random.default_rng(0), patience=20)
        q_fast = kin.ik_dls(ch, t, start)
        assert np.all(q_fast >= ch.lower_rad) and np.all(q_fast <= ch.upper_rad)
        assert np.all(q_ref >= ch.lower_rad) and np.all(q_ref <= ch.upper_rad)
        assert np.linalg.norm(kin.fk(ch, q_fast) - t) < 0.01  # mm
        assert np.linalg.norm(kin.fk(ch, q_ref) - kin.fk(ch, q_fast)) < 0.5


OVERLAPPING: dict[str, str] = {}  # found by `legbots corpus check`, not fixed yet


@pytest.mark.parametrize("rid", [pytest.param(r, marks=pytest.mark.xfail(
    reason=OVERLAPPING[r], strict=True)) if r in OVERLAPPING else r for r in IDS])
def test_no_two_links_interpenetrate_in_the_simulated_world(rid):
    """At the zero pose (the start) and the default posture, in the world the simulation builds.

    The pairs are those the simulation collides (parent and child of a joint excluded,
    README "Simulation"); the posture is the robot file's default gait's.
    """
    res = self_check(compiled(rid), corpus.load(rid).gait)
    assert [o.describe() for o in res.overlaps] == []


@pytest.mark.parametrize("rid", [pytest.param(r, marks=pytest.mark.xfail(
    reason=OVERLAPPING[r], strict=True)) if r in OVERLAPPING else r for r in IDS])
def test_no_corpus_robot_is_infeasible_at_its_defaults(rid):
    """The start check of every evaluation (SimSettings.max_start_overlap_mm) lets it walk."""
    res = simulate(compiled(rid), corpus.load(rid).gait, task("walk", 0.02))
    assert res.status is not Status.INFEASIBLE and res.terms["steps"] == 20


def golden_row(r: CompiledRobot) -> dict[str, float | int]:
    return {"mass_g": round(r.mass_kg * 1e3, 6), "links": len(r.links)}


@pytest.mark.parametrize("rid", IDS)
def test_total_mass_and_link_count_match_the_golden_table(rid):
    golden = json.loads(GOLDEN.read_text())
    assert rid in golden, f"{rid} missing from {GOLDEN.name}: regenerate it"
    row = golden_row(compiled(rid))
    assert row["links"] == golden[rid]["links"]
    assert row["mass_g"] == pytest.approx(golden[rid]["mass_g"], rel=1e-6)


def write_golden() -> None:
    """Rewrite the golden table from the shipped corpus at defaults (1 mm voxels)."""
    rows = {rid: golden_row(compiled(rid)) for rid in IDS}
    GOLDEN.write_text(json.dumps(rows, indent=2, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN} ({len(rows)} robots)")


if __name__ == "__main__":
    write_golden()
