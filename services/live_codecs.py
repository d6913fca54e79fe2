"""The live stream's key space and binary codecs (frames, geometry): no zenoh here.

:mod:`services.streaming` (zenoh's only home) publishes and subscribes with these;
any other reader (the README's numpy-only subscriber) can decode the payloads from
the layouts documented here and in the README.
"""

from __future__ import annotations

import json
import re
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from legbots_core.errors import LegbotsError
from legbots_core.robot import CompiledRobot

FRAME_VERSION = 1
FRAME_MAGIC = b"LBFR"
FRAME_HEADER = struct.Struct("<4sHHIdd")
"""Little-endian frame header (28 bytes): magic ``LBFR``, format version (u16), link count
n (u16), frame sequence number (u32), simulated time (f64, s), publication wall time
(f64, Unix s). Then n × 7 float32: x, y, z (m), qx, qy, qz, qw per link (link 0 the base)."""
_CHUNK = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}")


class StreamError(LegbotsError):
    """A bad key chunk or endpoint, or a hub that cannot be reached."""


def chunk(name: str) -> str:
    """``name`` if it is a valid key chunk (letters, digits, ``_.-``).

    Raises:
        StreamError: anything else (zenoh rejects ``*``, ``/``, ``$``...).
    """
    if not isinstance(name, str) or _CHUNK.fullmatch(name) is None:
        raise StreamError(f"{name!r} cannot name a stream key (use letters, digits, '_.-')")
    return name


def progress_key(run: str) -> str:
    """Key of a run's progress (``run`` may be ``*``)."""
    return f"legbots/runs/{run}/progress"


def eval_key(run: str, ev: str, what: str) -> str:
    """Key of an evaluation's ``meta`` or ``frame`` (``run``/``ev`` may be ``*``)."""
    return f"legbots/runs/{run}/evals/{ev}/{what}"


def geometry_key(robot_address: str) -> str:
    """Key of a robot's geometry."""
    return f"legbots/geometry/{robot_address}"


def run_token(run: str) -> str:
    """Liveliness key of a run."""
    return f"legbots/alive/runs/{run}"


def worker_token(run: str, index: int) -> str:
    """Liveliness key of a worker of a run."""
    return f"legbots/alive/workers/{run}/{index}"


# --- frames -------------------------------------------------------------------------------

def encode_frame(seq: int, t_s: float, poses: NDArray[np.floating[Any]],
                 t_pub: float | None = None) -> bytes:
    """One frame: header then (n, 7) float32 poses (x, y, z m, qx, qy, qz, qw)."""
    p = np.ascontiguousarray(poses, dtype="<f4")
    n = p.shape[0]
    head = FRAME_HEADER.pack(FRAME_MAGIC, FRAME_VERSION, n, seq & 0xFFFFFFFF, float(t_s),
                             time.time() if t_pub is None else t_pub)
    return head + p.tobytes()


@dataclass(frozen=True)
class Frame:
    """A decoded frame.

    Attributes:
        seq: sequence number within the evaluation.
        t_s: simulated time, s.
        t_pub: publication wall time, Unix s.
        poses: (n_links, 7) float32 x, y, z (m), qx, qy, qz, qw.
    """

    seq: int
    t_s: float
    t_pub: float
    poses: NDArray[np.float32]


def decode_frame(data: bytes) -> Frame:
    """Inverse of :func:`encode_frame`.

    Raises:
        ValueError: wrong magic, unknown version or a length that does not match.
    """
    if len(data) < FRAME_HEADER.size:
        raise ValueError(f"frame of {len(data)} bytes is shorter than its header")
    magic, version, n, seq, t_s, t_pub = FRAME_HEADER.unpack_from(data)
    if magic != FRAME_MAGIC:
        raise ValueError(f"not a legbots frame (magic {magic!r})")
    if version != FRAME_VERSION:
        raise ValueError(f"unknown frame version {version} (this reader knows {FRAME_VERSION})")
    if len(data) != FRAME_HEADER.size + 28 * n:
        raise ValueError(f"frame of {len(data)} bytes does not hold {n} links")
    poses = np.frombuffer(data, "<f4", offset=FRAME_HEADER.size).reshape(n, 7)
    return Frame(seq, t_s, t_pub, poses)



# --- geometry -----------------------------------------------------------------------------

GEOMETRY_MAGIC = b"LBGM"
GEOMETRY_VERSION = 1


@dataclass(frozen=True)
class Geometry:
    """What a viewer needs to draw a robot.

    Attributes:
        robot: robot name.
        links: per link, its name and its visuals as (mesh key, (4, 4) component ->
            link pose with translation in mm, kind ``part``/``model``).
        meshes: mesh key -> ((n, 3) float32 vertices in mm, (m, 3) uint32 faces).
    """

    robot: str
    links: tuple[tuple[str, tuple[tuple[str, NDArray[np.float64], str], ...]], ...]
    meshes: Mapping[str, tuple[NDArray[np.float32], NDArray[np.uint32]]]


def encode_geometry(robot: CompiledRobot) -> bytes:
    """``LBGM``, version (u32), JSON length (u32), JSON (links, mesh table), mesh blobs.

    Args:
        robot: the compiled robot (meshes in their solids' frames, mm; each visual's
            pose takes its mesh into its link).
    """
    blobs: list[bytes] = []
    table = []
    offset = 0
    for key, mesh in robot.meshes.items():
        v = np.ascontiguousarray(mesh.vertices, "<f4").tobytes()
        f = np.ascontiguousarray(mesh.faces, "<u4").tobytes()
        table.append({"key": key, "offset": offset, "vertices": len(mesh.vertices),
                      "faces": len(mesh.faces)})
        blobs += [v, f]
        offset += len(v) + len(f)
    head = json.dumps({"robot": robot.name, "meshes": table, "links": [
        {"name": link.name, "visuals": [{"mesh": vis.mesh, "pose_mm": list(vis.pose_mm),
                                         "kind": vis.kind} for vis in link.visuals]}
        for link in robot.links]}).encode()
    return GEOMETRY_MAGIC + struct.pack("<II", GEOMETRY_VERSION, len(head)) + head + b"".join(blobs)


def decode_geometry(data: bytes) -> Geometry:
    """Inverse of :func:`encode_geometry`.

    Raises:
        ValueError: not a geometry payload, or an unknown version.
    """
    if data[:4] != GEOMETRY_MAGIC:
        raise ValueError("not a legbots geometry payload")
    version, n = struct.unpack_from("<II", data, 4)
    if version != GEOMETRY_VERSION:
        raise ValueError(f"unknown geometry version {version}")
    head = json.loads(data[12:12 + n])
    base = 12 + n
    meshes = {}
    for m in head["meshes"]:
        o = base + m["offset"]
        v = np.frombuffer(data, "<f4", 3 * m["vertices"], o).reshape(-1, 3)
        f = np.frombuffer(data, "<u4", 3 * m["faces"], o + 12 * m["vertices"]).reshape(-1, 3)
        meshes[m["key"]] = (v, f)
    links = tuple((ln["name"], tuple((vis["mesh"], np.array(vis["pose_mm"]).reshape(4, 4),
                                      vis["kind"]) for vis in ln["visuals"]))
                  for ln in head["links"])
    return Geometry(head["robot"], links, meshes)
