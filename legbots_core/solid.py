"""Compile the solids of a component build: mesh, voxels, mass, collision shapes.

This is the per-part pipeline of the paper (§3.2): the CSG tree is evaluated
to a mesh, the mesh voxelized with the even-odd rule, the voxels give the mass
properties, and the tree (with details removed) gives the collision shapes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from legbots_core.component import Build, Component, Model, Part, Solid
from legbots_core.errors import ComponentError, GeometryError
from legbots_core.geometry import collision, csg, massprops, mesh, voxel
from legbots_core.geometry import transforms as tf
from legbots_core.geometry.collision import CollisionShape
from legbots_core.geometry.massprops import MassProperties
from legbots_core.geometry.mesh import Mesh, MeshSettings
from legbots_core.sources import tree_digest


@dataclass(frozen=True)
class CompileSettings:
    """Settings that change compiled geometry (all part of store addresses).

    Attributes:
        voxel_pitch_mm: voxel edge, mm (paper: 1 mm).
        retraction_mm: collision-shape shrink, mm (paper: 0.2 mm).
        mesh: polygonisation of curved primitives.
        column_samples: rays per voxel column for the mass properties.
    """

    voxel_pitch_mm: float = 1.0
    retraction_mm: float = collision.DEFAULT_RETRACTION_MM
    mesh: MeshSettings = field(default_factory=MeshSettings)
    column_samples: int = 8

    def __post_init__(self) -> None:
        if not self.voxel_pitch_mm > 0:
            raise GeometryError("voxel_pitch_mm must be positive")
        if self.retraction_mm < 0:
            raise GeometryError("retraction_mm must be non-negative")
        if self.column_samples < 1:
            raise GeometryError("column_samples must be at least 1")


DEFAULT_SETTINGS = CompileSettings()

_CORE = Path(__file__).resolve().parent
_DIGESTS: dict[tuple[str, ...], str] = {}
COMPILE_SOURCES = ("geometry", "solid.py", "component.py")
"""The core modules that turn a solid into a compiled solid (meshing, voxels, mass)."""


def core_digest(*names: str) -> str:
    """sha256 of the core's modules or packages ``names`` (paths and contents), their C
    kernels included (the voxel caster: a change of its arithmetic moves every address)."""
    got = _DIGESTS.get(names)
    if got is None:
        got = _DIGESTS[names] = tree_digest(_CORE, names, (".py", ".c"))
    return got


def compile_digest() -> str:
    """The digest of :data:`COMPILE_SOURCES`: part addresses change when the compiler does."""
    return core_digest(*COMPILE_SOURCES)


Matrix = NDArray[np.float64]
PLACED_MODEL = "model"
"""The name a placed model is compiled under in its own frame (so that every placement of
one model, in any component, shares one compiled solid and one store address)."""


@dataclass(frozen=True, eq=False)
class CompiledSolid:
    """One part or model, compiled.

    Attributes:
        name: the solid's name in its component.
        kind: ``"part"`` (printed) or ``"model"`` (bought).
        mesh: watertight mesh, mm, component frame.
        grid: inside voxels, on the lattice of the frame the solid was voxelized in
            (the component frame; a placed model's own frame, see :func:`split_placement`).
        mass: voxel mass properties (SI), component frame.
        collisions: retracted pure shapes, component frame.
    """

    name: str
    kind: str
    mesh: Mesh
    grid: voxel.VoxelGrid
    mass: MassProperties
    collisions: tuple[CollisionShape, ...]


_SPLITS: dict[str, tuple[Solid, Matrix | None]] = {}
"""``repr`` of a model -> :func:`split_placement` of it (see there)."""
MEMO_ENTRIES = 512
"""Entries a process-wide memo of this module keeps before it starts again."""


def split_placement(solid: Solid) -> tuple[Solid, Matrix | None]:
    """A bought model as (the model in its own frame, its placement), else (solid, None).

    A model (an XL-320 body, its horns) is the same item wherever a component puts
    it: when its tree is a rigid transform of a subtree, the subtree is compiled once
    (in its own frame, under the neutral name :data:`PLACED_MODEL`, without its
    anchors, which differ by name only) and the result moved (:func:`place_compiled`).
    Printed parts are compiled where they are.

    Models are memoized by their ``repr`` (every field, floats exact, types apart:
    equal reprs are the same tree), as every candidate of an optimizer builds the same
    servos again and a compile splits each several times; the returned model is
    shared (frozen), the placement a fresh copy.
    """
    if not isinstance(solid, Model):
        return solid, None
    memo = repr(solid)
    got = _SPLITS.get(memo)
    if got is None:
        got = _split_model(solid)
        if len(_SPLITS) >= MEMO_ENTRIES:
            _SPLITS.clear()
        _SPLITS[memo] = got
    if got[1] is None:  # not placed: the solid itself
        return solid, None
    return got[0], got[1].copy()


def _split_model(solid: Model) -> tuple[Solid, Matrix | None]:
    """:func:`split_placement` of a model, computed."""
    placement = np.eye(4)
    shape = solid.shape
    while isinstance(shape, csg.Transform) and tf.is_rigid(shape.m):
        placement = tf.mul(placement, shape.m)
        shape = shape.child
    if shape is solid.shape:
        return solid, None
    return (replace(solid, name=PLACED_MODEL, shape=csg.without_markers(shape), follows=None),
            placement)


def place_compiled(c: CompiledSolid, placement: Matrix, name: str) -> CompiledSolid:
    """``c`` moved by the rigid ``placement`` (mm) and named ``name`` (its grid stays put)."""
    m_si = placement.copy()
    m_si[:3, 3] *= massprops.MM
    return CompiledSolid(name, c.kind, c.mesh.transformed(placement), c.grid,
                         c.mass.transformed(m_si), tuple(s.moved(placement) for s in c.collisions))


def compile_solid(solid: Solid, settings: CompileSettings = DEFAULT_SETTINGS) -> CompiledSolid:
    """Mesh, voxelize and weigh one solid (a placed model in its own frame, then moved).

    Raises:
        GeometryError: empty or invalid geometry, nothing inside the voxel grid.
    """
    canonical, placement = split_placement(solid)
    if placement is not None:
        return place_compiled(compile_solid(canonical, settings), placement, solid.name)
    m = mesh.evaluate(solid.shape, settings.mesh)
    grid = voxel.voxelize(m, settings.voxel_pitch_mm)
    # Mass properties integrate the same rays exactly along Z over the voxel columns
    # (several rays per column): centre sampling alone gives a 2.2 mm wall 2 or 3
    # voxel layers at 1 mm (−9 %/+36 % of its mass). See voxel.column_moments.
    cm = voxel.column_moments(m, settings.voxel_pitch_mm, settings.column_samples)
    # Printed parts weigh density × the mesh's exact volume; models their fixed mass.
    exact_m3 = m.volume_mm3 * massprops.MM**3
    mass_kg = solid.mass_kg if isinstance(solid, Model) and solid.mass_kg is not None \
        else solid.density_kg_m3 * exact_m3
    mp = massprops.from_columns(cm, total_mass_kg=mass_kg)
    shapes = tuple(collision.collision_shapes(solid.shape, settings.retraction_mm))
    return CompiledSolid(solid.name, "part" if isinstance(solid, Part) else "model", m, grid, mp,
                         shapes)


@dataclass(frozen=True, eq=False)
class CompiledBuild:
    """Every solid of a build, compiled, with the build's total mass properties."""

    build: Build
    solids: tuple[CompiledSolid, ...]

    @property
    def mass(self) -> MassProperties:
        """All solids rigidly joined."""
        return massprops.combine([s.mass for s in self.solids])

    @property
    def parts(self) -> Sequence[CompiledSolid]:
        """The printed parts."""
        return [s for s in self.solids if s.kind == "part"]

    @property
    def models(self) -> Sequence[CompiledSolid]:
        """The bought models."""
        return [s for s in self.solids if s.kind == "model"]


def compile_component(component: Component, values: dict[str, float] | None = None,
                      settings: CompileSettings = DEFAULT_SETTINGS) -> CompiledBuild:
    """Build ``component`` at ``values`` and compile each solid.

    Raises:
        ComponentError: bad parameters or bad geometry; the message names the
            component, the solid and the parameters moved from their defaults.
    """
    b = component.build(values)
    out = []
    for s in b.solids:
        try:
            out.append(compile_solid(s, settings))
        except GeometryError as e:
            raise ComponentError(component.name,
                                 f"{s.name}: {e}{component.blame(b.params)}") from e
    return CompiledBuild(b, tuple(out))
