"""Trajectory recordings as zarr groups (zarr's home is the store package).

Layout of ``DIR.zarr``: arrays ``t_s`` (k,), ``link_poses`` (k, n_links, 7:
x, y, z in m, then the quaternion x, y, z, w), ``joint_rad`` (k, n_joints),
``target_rad`` (k, n_joints), ``feet`` (k, n_legs) bool; the group attributes
hold the metadata (JSON only: robot, parameters, gait, task, seed, score...).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import zarr
from numpy.typing import NDArray

ARRAYS = ("t_s", "link_poses", "joint_rad", "target_rad", "feet")


class RecordingLike(Protocol):
    """What :func:`write_recording` reads (legbots_core.sim.episode.Recording)."""

    @property
    def t_s(self) -> NDArray[np.float64]: ...
    @property
    def link_poses(self) -> NDArray[np.float64]: ...
    @property
    def joint_rad(self) -> NDArray[np.float64]: ...
    @property
    def target_rad(self) -> NDArray[np.float64]: ...
    @property
    def feet(self) -> NDArray[np.bool_]: ...


def _json(value: Any) -> Any:
    """Plain JSON types (zarr rejects numpy scalars in attributes)."""
    return json.loads(json.dumps(value, default=lambda v: v.item() if hasattr(v, "item")
                                 else str(v)))


def write_recording(path: str | Path, rec: RecordingLike, meta: Mapping[str, Any]) -> Path:
    """Write ``rec`` and ``meta`` to a new zarr group at ``path`` (replaced if present)."""
    p = Path(path)
    g = zarr.open_group(str(p), mode="w")
    for name in ARRAYS:
        data = np.asarray(getattr(rec, name))
        g.create_array(name, shape=data.shape, dtype=data.dtype)[...] = data
    g.attrs.put({"format": "legbots-recording", "version": 1, **_json(dict(meta))})
    return p


def read_recording(path: str | Path) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """The arrays and the metadata of a recording."""
    g = zarr.open_group(str(path), mode="r")
    arrays: dict[str, NDArray[Any]] = {}
    for name in ARRAYS:
        node = g[name]
        assert isinstance(node, zarr.Array), f"{path}: {name} is not an array"
        arrays[name] = np.asarray(node[...])
    return arrays, dict(g.attrs)
