"""Assembly: links, joints, tips and legs of the toy robot against independent computations."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from legbots_core.geometry import csg, massprops
from legbots_core.geometry import transforms as tf
from legbots_core.robot import assembled_csg, compile_robot
from legbots_core.robot.model import OMEGA_MAX_RAD_S, TAU_MAX_NM, matrix
from legbots_core.solid import CompileSettings, compile_component, compile_solid
from tests.legbots_core.robot.toy import REGISTRY


def test_one_link_per_node_and_one_joint_per_edge(toy_spec, toy_robot):
    assert [link.name for link in toy_robot.links] == [n.id for n in toy_spec.nodes]
    assert len(toy_robot.joints) == len(toy_spec.nodes) - 1
    for k, j in enumerate(toy_robot.joints):
        assert j.child == k + 1 and j.parent < j.child
        assert (j.effort_nm, j.velocity_rad_s) == (TAU_MAX_NM, OMEGA_MAX_RAD_S)
        assert (TAU_MAX_NM, OMEGA_MAX_RAD_S) == (0.5, 4 * math.pi)
    foot = toy_robot.joints[toy_robot.link_index("foot1") - 1]
    assert (foot.lower_rad, foot.upper_rad) == pytest.approx((math.radians(-120), math.radians(30)))


def test_total_mass_equals_the_components_compiled_apart(toy_spec, toy_robot):
    """Independent path: compile every node's component on its own and add the masses."""
    values = toy_spec.resolve()
    total = 0.0
    for n in toy_spec.nodes:
        comp = REGISTRY[n.component]
        params = {k: values[v] if isinstance(v, str) else v for k, v in n.params.items()}
        total += compile_component(comp, params).mass.mass_kg
    assert toy_robot.mass_kg == pytest.approx(total, rel=1e-12)


def test_horns_ride_on_the_link_across_their_joint(toy_robot):
    body = toy_robot.links[0]
    assert not any(v.name.endswith("_horns") for v in body.visuals)
    hip = toy_robot.links[toy_robot.link_index("hip1")]
    assert {v.name for v in hip.visuals} == {"toy_body/servo1_horns", "arm_u/u",
                                             "toy_foot/servo_horns"}
    assert toy_robot.links[toy_robot.link_index("foot1")].mass.mass_kg == pytest.approx(
        0.0167 + 1250.0 * 60 * 6 * 6 * 1e-9, rel=1e-9)


def test_child_pose_follows_the_anchor_convention(toy_spec, toy_robot):
    """T_child_in_parent = A_parent · Rz(zero + offset + q) · A_child⁻¹ (component frames)."""
    values = toy_spec.resolve()
    hip = REGISTRY["arm_u"].build({"Height": values["L1"], "Angle": 90})
    foot = REGISTRY["toy_foot"].build({"Length": values["L2"]})
    a_p = next(a.frame for a in hip.anchors() if a.name == "b")
    a_c = next(a.frame for a in foot.anchors() if a.name == "a")
    q = np.zeros(len(toy_robot.joints))
    jf = toy_robot.link_index("foot2") - 1
    q[jf] = 0.7
    poses = toy_robot.link_poses(q)
    ih, i_f = toy_robot.link_index("hip2"), toy_robot.link_index("foot2")
    hip_c = poses[ih] @ matrix(toy_robot.links[ih].component_pose_mm)
    foot_c = poses[i_f] @ matrix(toy_robot.links[i_f].component_pose_mm)
    expected = a_p @ tf.rotation_axis_angle((0, 0, 1), math.degrees(0.7)) @ tf.invert_rigid(a_c)
    np.testing.assert_allclose(tf.invert_rigid(hip_c) @ foot_c, expected, atol=1e-9)


def test_tips_at_zero_pose_match_the_assembled_csg_markers(toy_spec, toy_robot):
    tree = assembled_csg(toy_spec, REGISTRY)
    markers = np.array([m.position_mm for m in csg.markers(tree) if m.kind == "tip"])
    fk = toy_robot.tip_positions()
    assert len(markers) == len(fk) == 4
    for p in fk:
        assert np.min(np.linalg.norm(markers - p, axis=1)) < 1e-3  # 1e-6 m


def test_legs_are_ordered_counter_clockwise_from_front_left(toy_robot):
    angles = [leg.angle_rad for leg in toy_robot.legs]
    assert angles == sorted(angles)
    assert 0.0 < angles[0] < math.pi / 2  # front-left first
    tips = toy_robot.tip_positions()
    for leg in toy_robot.legs:
        x, y = tips[leg.tip, :2]
        assert math.atan2(y, x) % (2 * math.pi) == pytest.approx(leg.angle_rad)
        assert toy_robot.joints[leg.joints[-1]].child == toy_robot.tips[leg.tip].link
        assert toy_robot.joints[leg.joints[0]].parent == 0


def test_link_mass_is_the_combination_of_its_solids_in_the_link_frame(toy_robot):
    link = toy_robot.links[toy_robot.link_index("foot3")]
    moved = []
    for v in link.visuals:
        m = matrix(v.pose_mm)
        m[:3, 3] *= massprops.MM
        moved.append(next(s for s in _solids() if s[0] == v.name)[1].mass.transformed(m))
    ref = massprops.combine(moved)
    np.testing.assert_allclose(link.mass.com, ref.com, atol=1e-12)
    np.testing.assert_allclose(link.mass.inertia, ref.inertia, rtol=1e-9, atol=1e-15)


def _solids():
    b = REGISTRY["toy_foot"].build({"Length": 60})
    return [(f"toy_foot/{s.name}", compile_solid(s)) for s in b.solids]


def test_identical_solids_are_compiled_once(toy_spec):
    calls: list[str] = []

    def counting(component, values, solid, settings):
        assert dict(values) == component.resolve(values)
        calls.append(f"{component.name}/{solid.name}")
        return compile_solid(solid, settings)

    robot = compile_robot(toy_spec, REGISTRY, settings=CompileSettings(voxel_pitch_mm=2.0),
                          compile_fn=counting)
    distinct = {v.mesh for link in robot.links for v in link.visuals}
    assert len(calls) == len(distinct) == len(robot.meshes)
    # the body's plate, arm_u's U, toy_foot's bar, and one servo and one horn set for the
    # 4 + 4 servos of the body and the feet: bought models compile once in their own frame
    assert sorted(calls) == ["arm_u/u", "toy_body/model", "toy_body/model", "toy_body/plate",
                             "toy_foot/bar"]
    servos = {v.mesh for link in robot.links for v in link.visuals
              if v.kind == "model" and not v.name.endswith("_horns")}
    placed = [(link.name, v.pose_mm) for link in robot.links for v in link.visuals
              if v.mesh in servos]
    assert len(servos) == 1 and len(placed) == 8
    # one mesh, eight placements: four on the body, one in each foot's own frame (the
    # same pose in each, exactly: the compiler's products add no rounding noise to it)
    assert len(set(placed)) == 8
    assert len({pose for name, pose in placed if name == "body"}) == 4


def test_collision_shapes_are_in_the_link_frame(toy_robot):
    link = toy_robot.links[toy_robot.link_index("foot1")]
    boxes = sorted(s.size_mm for s in link.collisions)
    assert boxes == sorted([(24 - 0.4, 36 - 0.4, 24 - 0.4), (60 - 0.4, 6 - 0.4, 6 - 0.4)])
    bar = next(s for s in link.collisions if s.size_mm[0] > 50)
    idx = toy_robot.link_index("foot1")
    tip = np.array(next(t.position_mm for t in toy_robot.tips if t.link == idx))
    # the bar's far end face is at the tip
    end = bar.matrix @ np.array([bar.size_mm[0] / 2 + 0.2, 0, 0, 1])
    np.testing.assert_allclose(end[:3], tip, atol=1e-9)


def test_a_compiled_robot_is_plain_picklable_data(toy_robot):
    back = pickle.loads(pickle.dumps(toy_robot))
    assert back.joints == toy_robot.joints and back.tips == toy_robot.tips
    assert back.legs == toy_robot.legs
    np.testing.assert_array_equal(back.tip_positions(), toy_robot.tip_positions())


def test_a_spec_is_checked_again_against_other_components() -> None:
    # compile_robot checks a spec once per set of component objects: a registry that
    # swaps a component for another one gets the file checked (and refused) again.
    from components import REGISTRY as LIBRARY
    from components import corpus
    from legbots_core.robot.spec import RobotFileError

    spec = corpus.load("r01")
    compile_robot(spec, LIBRARY)
    swapped = dict(LIBRARY)
    swapped["arm_leg"] = LIBRARY["u_bar"]
    with pytest.raises(RobotFileError, match="unknown parameter"):
        compile_robot(spec, swapped)
    compile_robot(spec, LIBRARY)
