"""Pure-shape collision approximation read from the CSG tree (paper §3.2, Fig. 4).

The tree is walked with :data:`~legbots_core.geometry.csg.VISUAL_ONLY` and
:data:`~legbots_core.geometry.csg.NO_COLLISION` subtrees removed; the remaining
primitives are kept with their accumulated (rigid) transforms. A
:class:`~legbots_core.geometry.csg.Difference` keeps only its base: whatever it
subtracts is detail by construction, so the approximation errs on the solid
side. An :class:`~legbots_core.geometry.csg.Intersection` keeps its first
operand for the same reason. Every shape is then **retracted** (shrunk) by a
small margin so that neighbours at a joint do not touch through numerical noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from legbots_core.errors import GeometryError
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf

DEFAULT_RETRACTION_MM = 0.2
DROPPED_TAGS = frozenset({csg.VISUAL_ONLY, csg.NO_COLLISION})

Kind = Literal["box", "cylinder", "sphere"]


@dataclass(frozen=True)
class CollisionShape:
    """One pure shape of the approximation.

    Attributes:
        kind: ``"box"``, ``"cylinder"`` (axis = local Z) or ``"sphere"``.
        size_mm: box: full extents (x, y, z); cylinder: (radius, height, 0);
            sphere: (radius, 0, 0).
        pose: rigid (4, 4) pose of the shape's centre in the tree's frame, mm.
    """

    kind: Kind
    size_mm: tuple[float, float, float]
    pose: tuple[float, ...]

    @property
    def matrix(self) -> tf.Matrix:
        """The pose as a (4, 4) array."""
        return np.array(self.pose).reshape(4, 4)

    def moved(self, matrix: tf.Matrix) -> CollisionShape:
        """This shape under the rigid ``matrix`` (mm)."""
        return CollisionShape(self.kind, self.size_mm,
                              tuple(tf.mul(matrix, self.matrix).reshape(16)))

    def as_csg(self) -> csg.Node:
        """The shape as a CSG node (for meshing and checks)."""
        a, b, c = self.size_mm
        prim: csg.Node
        if self.kind == "box":
            prim = csg.Box((a, b, c))
        elif self.kind == "cylinder":
            prim = csg.Cylinder(a, b)
        else:
            prim = csg.Sphere(a)
        return prim.transform(self.matrix)


def _split_scale(m: tf.Matrix) -> tuple[tf.Matrix, np.ndarray]:
    """Write ``m`` = rigid · diag(scale) when its linear part allows it."""
    lin = m[:3, :3]
    scale = np.linalg.norm(lin, axis=0)
    if np.any(scale <= 0):
        raise GeometryError("degenerate transform above a collision primitive")
    rot = lin / scale
    if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-7) or np.linalg.det(rot) < 0:
        raise GeometryError("a collision primitive sits under a shear or a reflection")
    rigid = np.eye(4)
    rigid[:3, :3] = rot
    rigid[:3, 3] = m[:3, 3]
    return rigid, scale


def _primitive(node: csg.Node, m: tf.Matrix, retraction: float) -> CollisionShape:
    rigid, s = _split_scale(m)
    r = retraction
    if isinstance(node, csg.Box):
        size = np.asarray(node.size_mm) * s - 2 * r
        dims = (float(size[0]), float(size[1]), float(size[2]))
        kind: Kind = "box"
    elif isinstance(node, csg.Cylinder):
        if not np.isclose(s[0], s[1]):
            raise GeometryError("a cylinder scaled unevenly across its axis is not a pure shape")
        dims = (float(node.radius_mm * s[0] - r), float(node.height_mm * s[2] - 2 * r), 0.0)
        kind = "cylinder"
    elif isinstance(node, csg.Sphere):
        if not np.allclose(s, s[0]):
            raise GeometryError("a sphere scaled unevenly is not a pure shape")
        dims = (float(node.radius_mm * s[0] - r), 0.0, 0.0)
        kind = "sphere"
    else:  # pragma: no cover - guarded by the caller
        raise GeometryError(f"not a primitive: {type(node).__name__}")
    if min(d for d in dims if d != 0.0) <= 0.0:
        raise GeometryError(f"{kind} vanishes under a retraction of {retraction} mm")
    return CollisionShape(kind, dims, tuple(rigid.reshape(16)))


def collision_shapes(node: csg.Node,
                     retraction_mm: float = DEFAULT_RETRACTION_MM) -> list[CollisionShape]:
    """The pure-shape approximation of ``node``, each shape shrunk by ``retraction_mm``.

    Raises:
        GeometryError: a primitive is sheared, or vanishes under the retraction.
    """
    if retraction_mm < 0:
        raise GeometryError("retraction must be non-negative")
    out: list[CollisionShape] = []
    stack: list[tuple[csg.Node, tf.Matrix]] = [(node, tf.identity())]
    while stack:
        n, m = stack.pop()
        if isinstance(n, csg.Tagged):
            if not (n.tags & DROPPED_TAGS):
                stack.append((n.child, m))
        elif isinstance(n, csg.Transform):
            stack.append((n.child, tf.mul(m, n.m)))
        elif isinstance(n, csg.Union):
            stack.extend((c, m) for c in reversed(n.children))
        elif isinstance(n, csg.Difference):
            stack.append((n.base, m))
        elif isinstance(n, csg.Intersection):
            stack.append((n.children[0], m))
        elif isinstance(n, csg.Box | csg.Cylinder | csg.Sphere):
            out.append(_primitive(n, m, retraction_mm))
    return out
