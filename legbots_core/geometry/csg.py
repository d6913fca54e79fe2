"""Constructive solid geometry as immutable data, with markers.

A tree is made of primitives (:class:`Box`, :class:`Cylinder`, :class:`Sphere`,
all centred on their local origin, lengths in mm), a :class:`Transform` (a
general affine 4×4), booleans (:class:`Union`, :class:`Difference`,
:class:`Intersection`) and **markers** that carry metadata through the tree as
in the paper (§3.1): :class:`Anchor` and :class:`Tip` frames, whose pose is the
product of the transforms above them, and :class:`Tagged` subtrees
(:data:`VISUAL_ONLY` details such as holes and screws, :data:`NO_COLLISION`
material) that the collision approximation drops.

Nodes are frozen dataclasses: hashable, comparable, picklable values. The
helpers (``translate``, ``rotate``, ``+``, ``-``, ``&``) build new trees.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from legbots_core.errors import GeometryError
from legbots_core.geometry import transforms as tf

VISUAL_ONLY = "visual-only"
"""Tag: a detail (hole, screw, horn spline, fillet) kept in the mesh and the
mass but dropped from the collision approximation."""
NO_COLLISION = "no-collision"
"""Tag: solid material that takes part in the mesh and the mass but never in
collisions."""

Gender = Literal["male", "female"]

Matrix16 = tuple[float, ...]


def _freeze(m: tf.Matrix) -> Matrix16:
    return tuple(float(v) for v in np.asarray(m, dtype=np.float64).reshape(16))


class Node:
    """Base of every CSG node; gives the fluent helpers."""

    __slots__ = ()

    def transform(self, matrix: tf.Matrix) -> Transform:
        """This node under the affine 4×4 ``matrix``."""
        return Transform(_freeze(tf.as_matrix(matrix)), self)

    def translate(self, offset_mm: Sequence[float]) -> Transform:
        """This node moved by ``offset_mm`` (3,)."""
        return self.transform(tf.translation(offset_mm))

    def rotate(self, angles_deg: Sequence[float]) -> Transform:
        """This node rotated about X, then Y, then Z (degrees), as OpenSCAD ``rotate``."""
        return self.transform(tf.rotation_xyz(angles_deg))

    def rotate_about(self, axis: Sequence[float], angle_deg: float) -> Transform:
        """This node rotated by ``angle_deg`` about ``axis`` through the origin."""
        return self.transform(tf.rotation_axis_angle(axis, angle_deg))

    def tag(self, *tags: str) -> Tagged:
        """This subtree carrying ``tags`` (for example :data:`VISUAL_ONLY`)."""
        return Tagged(self, frozenset(tags))

    def __add__(self, other: Node) -> Union:
        return union(self, other)

    def __sub__(self, other: Node) -> Difference:
        if isinstance(self, Difference):
            return Difference(self.base, (*self.cuts, other))
        return Difference(self, (other,))

    def __and__(self, other: Node) -> Intersection:
        return Intersection((self, other))


def _positive(name: str, *values: float) -> None:
    for v in values:
        if not (np.isfinite(v) and v > 0.0):
            raise GeometryError(f"{name}: dimensions must be finite and positive, got {values}")


@dataclass(frozen=True, slots=True)
class Box(Node):
    """A box of ``size_mm`` (x, y, z) centred on the origin."""

    size_mm: tuple[float, float, float]

    def __post_init__(self) -> None:
        _positive("box", *self.size_mm)


@dataclass(frozen=True, slots=True)
class Cylinder(Node):
    """A cylinder of ``radius_mm`` and ``height_mm`` along local Z, centred on the origin."""

    radius_mm: float
    height_mm: float

    def __post_init__(self) -> None:
        _positive("cylinder", self.radius_mm, self.height_mm)


@dataclass(frozen=True, slots=True)
class Sphere(Node):
    """A sphere of ``radius_mm`` centred on the origin."""

    radius_mm: float

    def __post_init__(self) -> None:
        _positive("sphere", self.radius_mm)


@dataclass(frozen=True, slots=True)
class Transform(Node):
    """``child`` under an affine transform (row-major 4×4 flattened to 16 floats)."""

    matrix: Matrix16
    child: Node

    @property
    def m(self) -> tf.Matrix:
        """The transform as a (4, 4) float64 array."""
        return np.array(self.matrix, dtype=np.float64).reshape(4, 4)


@dataclass(frozen=True, slots=True)
class Union(Node):
    """The union of ``children``."""

    children: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class Difference(Node):
    """``base`` minus every node of ``cuts``."""

    base: Node
    cuts: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class Intersection(Node):
    """The intersection of ``children``."""

    children: tuple[Node, ...]


@dataclass(frozen=True, slots=True)
class Anchor(Node):
    """A frame where a compatible anchor of another component attaches.

    The frame is the accumulated transform at this node: origin on the joint
    axis, local Z along the axis (for a male anchor, the motor shaft pointing
    out of the horn). A male and a female anchor of the same ``connector``
    form one joint.
    """

    name: str
    gender: Gender
    connector: str = "xl320"

    def __post_init__(self) -> None:
        if self.gender not in ("male", "female"):
            raise GeometryError(f"anchor '{self.name}': gender must be male or female")


@dataclass(frozen=True, slots=True)
class Tip(Node):
    """A foot tip: the point of a leg that touches the ground."""

    name: str = "tip"


@dataclass(frozen=True, slots=True)
class Tagged(Node):
    """``child`` carrying ``tags`` (see :data:`VISUAL_ONLY`, :data:`NO_COLLISION`)."""

    child: Node
    tags: frozenset[str] = field(default_factory=frozenset)


def union(*nodes: Node) -> Union:
    """Union of ``nodes``, flattening nested unions."""
    flat: list[Node] = []
    for n in nodes:
        flat.extend(n.children if isinstance(n, Union) else (n,))
    return Union(tuple(flat))


def group(*nodes: Node) -> Union:
    """Alias of :func:`union`, reads better for markers placed beside solids."""
    return union(*nodes)


def is_marker(node: Node) -> bool:
    """True for nodes that carry no material (anchors and tips)."""
    return isinstance(node, Anchor | Tip)


def without_markers(node: Node) -> Node:
    """``node`` with its anchors and tips left out (they carry no material): the tree a
    solid's geometry depends on, whatever its markers are called."""
    if isinstance(node, Transform):
        return Transform(node.matrix, without_markers(node.child))
    if isinstance(node, Tagged):
        return Tagged(without_markers(node.child), node.tags)
    if isinstance(node, Union):  # markers, bare or placed, carry no material
        return Union(tuple(without_markers(c) for c in node.children if has_material(c)))
    if isinstance(node, Intersection):
        return Intersection(tuple(without_markers(c) for c in node.children
                                  if has_material(c)))
    if isinstance(node, Difference):
        return Difference(without_markers(node.base),
                          tuple(without_markers(c) for c in node.cuts if has_material(c)))
    return node


@dataclass(frozen=True)
class MarkerFrame:
    """A marker found in a tree, with its accumulated pose.

    Attributes:
        kind: ``"anchor"`` or ``"tip"``.
        name: the marker's name.
        frame: (4, 4) pose in the tree's root frame (mm).
        gender: ``"male"``/``"female"`` for anchors, ``None`` for tips.
        connector: the anchor's connector type, ``None`` for tips.
        tags: tags of the subtrees enclosing the marker.
    """

    kind: Literal["anchor", "tip"]
    name: str
    frame: tf.Matrix
    gender: Gender | None = None
    connector: str | None = None
    tags: frozenset[str] = frozenset()

    @property
    def position_mm(self) -> tf.Matrix:
        """Origin of the frame (3,)."""
        return self.frame[:3, 3].copy()


def walk(node: Node, matrix: tf.Matrix | None = None,
         tags: frozenset[str] = frozenset()) -> Iterator[tuple[Node, tf.Matrix, frozenset[str]]]:
    """Yield every node with its accumulated transform and inherited tags, depth first."""
    m = tf.identity() if matrix is None else matrix
    stack: list[tuple[Node, tf.Matrix, frozenset[str]]] = [(node, m, tags)]
    while stack:
        n, mm, tg = stack.pop()
        yield n, mm, tg
        if isinstance(n, Transform):
            stack.append((n.child, tf.mul(mm, n.m), tg))
        elif isinstance(n, Union | Intersection):
            stack.extend((c, mm, tg) for c in reversed(n.children))
        elif isinstance(n, Difference):
            stack.extend((c, mm, tg) for c in reversed((n.base, *n.cuts)))
        elif isinstance(n, Tagged):
            stack.append((n.child, mm, tg | n.tags))


def markers(node: Node) -> list[MarkerFrame]:
    """Every anchor and tip of ``node`` with its pose in the root frame, in tree order.

    Raises:
        GeometryError: a marker sits under a transform that is not rigid (its
            frame would not be a pose).
    """
    out: list[MarkerFrame] = []
    for n, m, tg in walk(node):
        if not is_marker(n):
            continue
        if not tf.is_rigid(m, tol=1e-7):
            name = getattr(n, "name", "?")
            raise GeometryError(f"marker '{name}' sits under a non-rigid transform")
        if isinstance(n, Anchor):
            out.append(MarkerFrame("anchor", n.name, m.copy(), n.gender, n.connector, tg))
        elif isinstance(n, Tip):
            out.append(MarkerFrame("tip", n.name, m.copy(), None, None, tg))
    return out


def has_material(node: Node) -> bool:
    """True when the tree holds at least one primitive (markers alone are empty)."""
    return any(isinstance(n, Box | Cylinder | Sphere) for n, _, _ in walk(node))


SHAPE_DECIMALS = 9
"""Floats of a tree are rounded to 1e-9 mm in :func:`as_data`, so that last-bit
differences of trigonometry between machines do not split content digests."""


def as_data(value: Any) -> Any:
    """A CSG tree (or a solid holding one) as nested JSON data: class names and fields,
    sets sorted, floats rounded to :data:`SHAPE_DECIMALS` (deterministic in any process)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {"type": type(value).__name__}
        for f in dataclasses.fields(value):
            out[f.name] = as_data(getattr(value, f.name))
        return out
    if isinstance(value, frozenset | set):
        return sorted(as_data(v) for v in value)
    if isinstance(value, list | tuple):
        return [as_data(v) for v in value]
    if isinstance(value, float):
        return round(value, SHAPE_DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0
    return value


_DIGESTS: dict[str, str] = {}
"""``repr`` of a tree or solid -> its :func:`content_digest`."""
_DIGEST_ENTRIES = 512


def content_digest(value: Any) -> str:
    """sha256 of :func:`as_data` as sorted, compact JSON.

    Memoized by ``repr``: nodes and solids are frozen dataclasses whose repr names
    every field with its exact value and type (``1`` and ``1.0``, which compare
    equal, apart), so equal reprs have equal data; an optimizer's every candidate
    digests the same servo trees again.
    """
    memo = repr(value)
    got = _DIGESTS.get(memo)
    if got is None:
        text = json.dumps(as_data(value), sort_keys=True, separators=(",", ":"))
        got = hashlib.sha256(text.encode()).hexdigest()
        if len(_DIGESTS) >= _DIGEST_ENTRIES:
            _DIGESTS.clear()
        _DIGESTS[memo] = got
    return got
