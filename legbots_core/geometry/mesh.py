"""Evaluate CSG trees to watertight triangle meshes with manifold3d.

This module is manifold3d's only home in legbots. Meshes come back in float64
(``to_mesh64``), as mass properties need it (docs/ecosystem.md §4). Cylinders and
spheres are polygonised with :attr:`MeshSettings.circular_segments` segments;
the default 64 keeps a cylinder's volume error at 0.16 % (< 0.5 %), since the
area of a regular n-gon inscribed in a circle is (n / 2π)·sin(2π / n) of it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import manifold3d
import numpy as np
from manifold3d import Manifold, OpType
from numpy.typing import NDArray

from legbots_core.errors import GeometryError
from legbots_core.geometry import csg
from legbots_core.geometry import transforms as tf


@dataclass(frozen=True)
class MeshSettings:
    """How curved primitives are polygonised.

    Attributes:
        circular_segments: segments around a cylinder or a sphere's equator
            (a multiple of 4 for spheres, rounded up by manifold3d).
    """

    circular_segments: int = 64

    def __post_init__(self) -> None:
        if self.circular_segments < 8:
            raise GeometryError("circular_segments must be at least 8")


DEFAULT_MESH = MeshSettings()


@dataclass(frozen=True, eq=False)
class Mesh:
    """A closed, consistently wound triangle mesh in mm.

    Attributes:
        vertices: (n, 3) float64 vertex positions, mm.
        faces: (m, 3) int64 vertex indices, counter-clockwise seen from outside.
    """

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]

    @property
    def triangles(self) -> NDArray[np.float64]:
        """(m, 3, 3) triangle corner positions, mm."""
        return self.vertices[self.faces]

    @property
    def volume_mm3(self) -> float:
        """Signed volume by the divergence theorem, mm³."""
        t = self.triangles
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    @property
    def bounds_mm(self) -> NDArray[np.float64]:
        """(2, 3) axis-aligned bounds (min row, max row), mm."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def transformed(self, matrix: NDArray[np.float64]) -> Mesh:
        """This mesh under the affine 4×4 ``matrix`` (winding flipped for reflections)."""
        v = tf.mul(self.vertices, matrix[:3, :3].T) + matrix[:3, 3]
        f = self.faces if np.linalg.det(matrix[:3, :3]) > 0 else self.faces[:, ::-1].copy()
        return Mesh(v, f)

    @staticmethod
    def concatenate(meshes: list[Mesh]) -> Mesh:
        """Several closed meshes as one (a disjoint union of shells, no boolean)."""
        if not meshes:
            return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.faces + o for m, o in zip(meshes, offsets, strict=True)]),
        )


def _to_manifold(node: csg.Node, settings: MeshSettings) -> Manifold | None:
    """Recursive translation; markers give ``None`` (no material)."""
    seg = settings.circular_segments
    if isinstance(node, csg.Box):
        return Manifold.cube(node.size_mm, center=True)
    if isinstance(node, csg.Cylinder):
        return Manifold.cylinder(node.height_mm, node.radius_mm, node.radius_mm,
                                 circular_segments=seg, center=True)
    if isinstance(node, csg.Sphere):
        return Manifold.sphere(node.radius_mm, circular_segments=seg)
    if isinstance(node, csg.Transform):
        inner = _to_manifold(node.child, settings)
        return None if inner is None else inner.transform(node.m[:3, :].tolist())
    if isinstance(node, csg.Tagged):
        return _to_manifold(node.child, settings)
    if isinstance(node, csg.Anchor | csg.Tip):
        return None
    if isinstance(node, csg.Union):
        parts = [m for m in (_to_manifold(c, settings) for c in node.children) if m is not None]
        if not parts:
            return None
        return parts[0] if len(parts) == 1 else Manifold.batch_boolean(parts, OpType.Add)
    if isinstance(node, csg.Difference):
        base = _to_manifold(node.base, settings)
        if base is None:
            return None
        cuts = [m for m in (_to_manifold(c, settings) for c in node.cuts) if m is not None]
        return base if not cuts else Manifold.batch_boolean([base, *cuts], OpType.Subtract)
    if isinstance(node, csg.Intersection):
        parts = [m for m in (_to_manifold(c, settings) for c in node.children) if m is not None]
        if not parts:
            return None
        return parts[0] if len(parts) == 1 else Manifold.batch_boolean(parts, OpType.Intersect)
    raise GeometryError(f"unknown CSG node {type(node).__name__}")


def start_threads(n: int = 1) -> int:
    """Start manifold3d's thread pool with ``n`` threads, before its first operation.

    manifold3d runs its booleans on a TBB pool that TBB sizes, once per process, by the
    CPUs the thread starting it may run on: a thread per CPU. On robot-sized meshes the
    extra threads mostly wait busily. On a 2-core machine a pool of two took 1.12-1.44
    times the CPU of a pool of one for a new r01 candidate, for 0.79-1.05 times its wall
    (docs/sim-speed.md, One CSG thread), and an evaluator holds one CPU of a pool of
    them. So the calling thread is held to ``n`` of its CPUs while a first small boolean
    starts the pool, then given them all back. The pool's thread count does not change a
    result's bits (the corpus compiles to the same bytes with 1 and 2;
    tests/components/test_cpu.py).

    Returns:
        the pool's threads; 0 when this system cannot hold a thread to some CPUs, or the
        pool had been started here already (its size stays what it was).
    """
    global _pool_threads
    if _pool_threads or not hasattr(os, "sched_setaffinity"):
        return 0
    cpus = os.sched_getaffinity(0)
    held = set(sorted(cpus)[:max(1, n)])
    try:
        os.sched_setaffinity(0, held)
    except OSError:  # a sandbox that forbids it: the pool starts as TBB sizes it
        return 0
    try:
        (Manifold.cube((1.0, 1.0, 1.0)) - Manifold.sphere(0.7, 16)).to_mesh()
    finally:
        os.sched_setaffinity(0, cpus)
    _pool_threads = len(held)
    return _pool_threads


_pool_threads = 0
"""The threads :func:`start_threads` started manifold3d's pool with (0: not called)."""


def evaluate(node: csg.Node, settings: MeshSettings = DEFAULT_MESH) -> Mesh:
    """Evaluate ``node`` to a watertight mesh.

    Raises:
        GeometryError: the result is empty, or manifold3d reports it invalid.
    """
    man = _to_manifold(node, settings)
    if man is None or man.is_empty():
        raise GeometryError("the CSG tree evaluates to an empty solid")
    status = man.status()
    if status != manifold3d.Error.NoError:
        raise GeometryError(f"the CSG tree does not evaluate to a manifold solid ({status})")
    m64 = man.to_mesh64()
    verts = np.asarray(m64.vert_properties, dtype=np.float64)[:, :3].copy()
    faces = np.asarray(m64.tri_verts, dtype=np.int64).copy()
    if len(faces) == 0:
        raise GeometryError("the CSG tree evaluates to an empty solid")
    return Mesh(verts, faces)


def from_arrays(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> Mesh:
    """Validate an external triangle soup as a closed manifold mesh.

    Raises:
        GeometryError: the mesh is not closed or not manifold.
    """
    man = Manifold(manifold3d.Mesh(vert_properties=np.asarray(vertices, np.float32),
                                   tri_verts=np.asarray(faces, np.uint32)))
    if man.status() != manifold3d.Error.NoError:
        raise GeometryError(f"mesh is not a closed manifold ({man.status()})")
    return Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
