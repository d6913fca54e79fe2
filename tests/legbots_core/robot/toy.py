"""A toy component registry for the robot core tests (independent of the corpus).

``toy_body`` carries one servo per leg (male anchors ``leg1..legN``, shafts
vertical); ``arm_u`` is the library's U bracket (two female anchors);
``toy_foot`` carries a servo (male anchor ``a``) and a bar ending in a tip.
"""

from __future__ import annotations

from collections.abc import Mapping

from components import arm_u, xl320
from legbots_core.component import Build, Component, Param, Part
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf


def _body(p: Mapping[str, float]) -> Build:
    size, n = p["Size"], int(p["Legs"])
    models = []
    for k in range(n):
        az = 45.0 + k * 360.0 / n
        pose = tf.rotation_axis_angle((0, 0, 1), az) @ tf.translation((size + 20.0, 0, 0)) \
            @ tf.rotation_axis_angle((0, 0, 1), 90.0)
        models.extend(xl320.servo_models(pose, prefix=f"servo{k + 1}", anchor=f"leg{k + 1}"))
    plate = csg.Box((2 * size, 2 * size, 3.0)).translate((0, 0, -15.0))
    return Build("toy_body", dict(p), parts=(Part("plate", plate),), models=tuple(models))


def _foot(p: Mapping[str, float]) -> Build:
    length = p["Length"]
    bar = csg.Box((length, 6.0, 6.0)).translate((length / 2.0, -20.0, 0.0))
    tip = csg.Tip("tip").translate((length, -20.0, 0.0))
    return Build("toy_foot", dict(p), parts=(Part("bar", csg.union(bar, tip)),),
                 models=xl320.servo_models(anchor="a"))


TOY_BODY = Component("toy_body", (Param("Size", 30, 20, 100), Param("Legs", 4, 3, 8, "count")),
                     _body)
TOY_FOOT = Component("toy_foot", (Param("Length", 60, 30, 150),), _foot)
REGISTRY = {c.name: c for c in (TOY_BODY, TOY_FOOT, arm_u.COMPONENT)}

TOY_ROBOT = """
name = "toy"
doc = "a toy quadruped"

[params]
BODY = { default = 30, min = 20, max = 60, unit = "mm" }
L1 = { default = 40, min = 25, max = 80 }
L2 = { default = 60, min = 30, max = 120 }

[[node]]
id = "body"
component = "toy_body"
params = { Size = "BODY", Legs = 4 }

[[chain]]
parent = "body"
anchors = ["leg1", "leg2", "leg3", "leg4"]

[[chain.node]]
id = "hip"
component = "arm_u"
params = { Height = "L1", Angle = 90 }

[[chain.node]]
id = "foot"
component = "toy_foot"
params = { Length = "L2" }
range_deg = [-120, 30]
"""
