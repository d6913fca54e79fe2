"""Payloads: zarr 3 groups held as in-memory files, and their digest.

zarr lives only in the ``store`` package. A payload is one zarr group:
JSON-native metadata in the group's attributes and named numeric arrays, each
compressed with zstd in a single chunk (small artifacts are dominated by file
count, docs/ecosystem.md §5). Boolean arrays are bit-packed with :func:`numpy.packbits`
along their last axis before compression (1 bit per voxel), their shape kept
in the array's attributes.

The group's files are built in memory (directly, byte for byte as zarr's own
writer gives them: :func:`encode_with_zarr`) so that their exact bytes are known
before anything is written: the payload digest is the sha256 over every file,
in sorted path order, of ``path NUL size NUL bytes``. Any root (a local
directory, S3) then stores those files verbatim, and the directory on disk is
an ordinary zarr group that ``zarr.open_group`` reads.

zarr itself is imported only by those two reference paths (:func:`encode_with_zarr`,
:func:`decode_with_zarr`): the direct files need numcodecs' zstd alone, and importing zarr
costs every process that opens a store (each evaluator, ``legbots runs``) about 0.25 s.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numcodecs import Zstd  # type: ignore[import-untyped]
from numpy.typing import NDArray

from legbots_core.cache import CacheError

if TYPE_CHECKING:
    from zarr.core.buffer import Buffer

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
_PACKED = "packed_bool_shape"
ZSTD_LEVEL = 3
_ZSTD = Zstd(level=ZSTD_LEVEL, checksum=False)
_DTYPES = frozenset({"bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32",
                     "uint64", "float32", "float64"})


def _json_native(value: Any, where: str) -> Any:
    """``value`` converted to JSON-native types (zarr rejects numpy scalars, docs/ecosystem.md §5).

    Raises:
        CacheError: a value JSON cannot hold (NaN, objects, non-string keys).
    """
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        if value != value or value in (float("inf"), float("-inf")):
            raise CacheError(f"{where}: non-finite number {value!r} in metadata")
        return value
    if isinstance(value, np.generic):
        return _json_native(value.item(), where)
    if isinstance(value, np.ndarray):
        return _json_native(value.tolist(), where)
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise CacheError(f"{where}: metadata keys must be strings, got {k!r}")
            out[k] = _json_native(v, f"{where}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [_json_native(v, where) for v in value]
    raise CacheError(f"{where}: {type(value).__name__} is not JSON-native")


def encode(attrs: Mapping[str, Any], arrays: Mapping[str, NDArray[Any]]) -> dict[str, bytes]:
    """A zarr group of ``attrs`` and ``arrays`` as relative path -> file bytes.

    Writes the files directly (:func:`_direct_files`): the bytes zarr 3 writes
    for this layout (:func:`encode_with_zarr`), without zarr's event-loop round
    trips, which cost about 5 ms per array. An array outside that layout (a
    0-d one) goes through zarr.

    Raises:
        CacheError: a bad array name, a non-numeric array or non-JSON metadata.
    """
    native = _json_native(dict(attrs), "attrs")
    prepared = _prepared(arrays)
    if any(data.ndim == 0 or data.dtype.name not in _DTYPES for data, _ in prepared.values()):
        return encode_with_zarr(attrs, arrays)
    files = {"zarr.json": _dumps({"attributes": native, "zarr_format": 3,
                                  "node_type": "group"})}
    for name, (data, extra) in prepared.items():
        files.update(_direct_files(name, data, extra))
    return files


def _prepared(arrays: Mapping[str, NDArray[Any]]) -> dict[str, tuple[NDArray[Any],
                                                                     dict[str, Any]]]:
    """Name -> (the C-ordered array as stored, its zarr attributes), in sorted name order.

    Raises:
        CacheError: a bad array name or a non-numeric array.
    """
    out = {}
    for name in sorted(arrays):
        if _NAME.fullmatch(name) is None:
            raise CacheError(f"bad array name {name!r}")
        data = np.require(arrays[name], requirements="C")
        extra: dict[str, Any] = {}
        if data.dtype == np.bool_:
            extra[_PACKED] = list(data.shape)
            data = np.packbits(data if data.ndim else data.reshape(1), axis=-1)
        if data.dtype.kind not in "biuf":
            raise CacheError(f"array {name!r}: dtype {data.dtype} is not numeric")
        out[name] = (data, extra)
    return out


def _dumps(doc: Mapping[str, Any]) -> bytes:
    """JSON as zarr 3 writes its metadata documents."""
    return json.dumps(doc, indent=2, allow_nan=True).encode()


def _direct_files(name: str, data: NDArray[Any], extra: Mapping[str, Any]) -> dict[str, bytes]:
    """The files zarr 3 writes for one array of ``data`` (n-d, a single chunk, zstd).

    zarr omits a chunk whose bytes all equal the fill value 0 (for floats it
    compares bit patterns, so −0.0 is written), and gives one-byte types the
    ``bytes`` codec without an endianness.
    """
    shape = [int(n) for n in data.shape]
    little = data.astype(data.dtype.newbyteorder("<"), copy=False)
    codecs: list[dict[str, Any]] = [{"name": "bytes"}]
    if data.dtype.itemsize > 1:
        codecs[0]["configuration"] = {"endian": "little"}
    codecs.append({"name": "zstd", "configuration": {"level": ZSTD_LEVEL, "checksum": False}})
    meta = {"shape": shape, "data_type": data.dtype.name,
            "chunk_grid": {"name": "regular",
                           "configuration": {"chunk_shape": [max(1, n) for n in shape]}},
            "chunk_key_encoding": {"name": "default", "configuration": {"separator": "/"}},
            "fill_value": 0.0 if data.dtype.kind == "f" else 0, "codecs": codecs,
            "attributes": dict(extra), "zarr_format": 3, "node_type": "array",
            "storage_transformers": []}
    out = {f"{name}/zarr.json": _dumps(meta)}
    raw = little.tobytes()
    if data.size and np.frombuffer(raw, dtype=np.uint8).any():
        out[f"{name}/c" + "/0" * len(shape)] = bytes(_ZSTD.encode(raw))
    return out


def encode_with_zarr(attrs: Mapping[str, Any],
                     arrays: Mapping[str, NDArray[Any]]) -> dict[str, bytes]:
    """:func:`encode` through zarr's own writer (the reference its direct files match).

    Raises:
        CacheError: a bad array name, a non-numeric array or non-JSON metadata.
    """
    import zarr  # the reference path only (module docstring)
    from zarr.codecs import ZstdCodec
    from zarr.storage import MemoryStore

    native = _json_native(dict(attrs), "attrs")
    files: dict[str, Buffer] = {}
    group = zarr.open_group(store=MemoryStore(files), mode="w", attributes=native)
    for name, (data, extra) in _prepared(arrays).items():
        chunks = tuple(max(1, n) for n in data.shape) if data.ndim else ()
        arr = group.create_array(name, shape=data.shape, dtype=data.dtype, chunks=chunks,
                                 compressors=ZstdCodec(level=ZSTD_LEVEL), fill_value=0,
                                 attributes=extra)
        if data.size:
            arr[...] = data
    return {k: v.to_bytes() for k, v in files.items()}


def _direct_array(name: str, files: Mapping[str, bytes]) -> NDArray[Any] | None:
    """One array of the exact layout :func:`encode` writes, read without zarr's machinery.

    zarr's synchronous API costs about 1 ms per array in event-loop round trips,
    which dominates small artifacts; this reads the layout it wrote (one chunk,
    codecs ``bytes`` little-endian then ``zstd``, default ``/`` chunk keys)
    directly, and returns None for anything else so that zarr reads it instead.
    """
    meta = json.loads(files[f"{name}/zarr.json"])
    shape = tuple(int(n) for n in meta.get("shape", ()))
    codecs = meta.get("codecs", [])
    if (meta.get("zarr_format") != 3 or meta.get("node_type") != "array"
            or meta.get("storage_transformers") or [c.get("name") for c in codecs]
            != ["bytes", "zstd"]
            or codecs[0].get("configuration", {}).get("endian", "little") != "little"
            or meta.get("chunk_grid", {}).get("configuration", {}).get("chunk_shape") is None
            or tuple(meta["chunk_grid"]["configuration"]["chunk_shape"])
            != tuple(max(1, n) for n in shape)
            or meta.get("chunk_key_encoding") != {"name": "default",
                                                  "configuration": {"separator": "/"}}
            or meta.get("data_type") not in _DTYPES):
        return None
    dtype = np.dtype(meta["data_type"]).newbyteorder("<")
    key = f"{name}/c" + "/0" * len(shape)
    if key not in files:  # chunks holding only the fill value are not written
        data = np.full(shape, meta["fill_value"], dtype=dtype.newbyteorder("="))
    else:
        raw = _ZSTD.decode(files[key])
        data = np.frombuffer(raw, dtype=dtype).reshape(shape).astype(dtype.newbyteorder("="))
    packed = meta.get("attributes", {}).get(_PACKED)
    if packed is not None:
        full = tuple(int(n) for n in packed)
        data = np.unpackbits(data, axis=-1, count=full[-1] if full else 1).view(
            np.bool_).reshape(full)
    return data


def decode(files: Mapping[str, bytes]) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """The (attrs, arrays) of a payload written by :func:`encode`.

    Arrays in the layout :func:`encode` writes are read directly
    (:func:`_direct_array`); any other layout goes through zarr
    (:func:`decode_with_zarr`), which gives the same result.

    Raises:
        CacheError: the files do not form a readable payload.
    """
    try:
        root = json.loads(files["zarr.json"])
        names = sorted(k[:-len("/zarr.json")] for k in files
                       if k.endswith("/zarr.json") and k.count("/") == 1)
        arrays = {}
        for name in names:
            a = _direct_array(name, files)
            if a is None:
                return decode_with_zarr(files)
            arrays[name] = a
        if root.get("node_type") != "group" or root.get("zarr_format") != 3:
            return decode_with_zarr(files)
        return dict(root.get("attributes", {})), arrays
    except (KeyError, ValueError, TypeError, AttributeError, RuntimeError) as e:
        raise CacheError(f"unreadable payload: {e}") from e


def decode_with_zarr(files: Mapping[str, bytes]) -> tuple[dict[str, Any],
                                                          dict[str, NDArray[Any]]]:
    """:func:`decode` through zarr's own reader (any layout zarr 3 can read).

    Raises:
        CacheError: the files do not form a readable payload.
    """
    import zarr  # layouts the direct reader does not take
    from zarr.core.buffer import cpu
    from zarr.storage import MemoryStore

    try:
        held: dict[str, Buffer] = {k: cpu.Buffer.from_bytes(v) for k, v in files.items()}
        store = MemoryStore(held)
        group = zarr.open_group(store=store, mode="r")
        attrs = dict(group.attrs.asdict())
        arrays: dict[str, NDArray[Any]] = {}
        for name, arr in group.arrays():
            data = np.asarray(arr[...])
            packed: Any = arr.attrs.get(_PACKED)
            if packed is not None:
                shape = tuple(int(n) for n in packed)
                last = shape[-1] if shape else 1
                data = np.unpackbits(data, axis=-1, count=last).view(np.bool_).reshape(shape)
            arrays[name] = data
    except (KeyError, ValueError, TypeError, json.JSONDecodeError) as e:
        raise CacheError(f"unreadable payload: {e}") from e
    return attrs, arrays


def payload_digest(files: Mapping[str, bytes]) -> str:
    """sha256 over every file in sorted path order: ``path NUL size NUL bytes``."""
    h = hashlib.sha256()
    for path in sorted(files):
        data = files[path]
        h.update(path.encode())
        h.update(b"\0")
        h.update(str(len(data)).encode())
        h.update(b"\0")
        h.update(data)
    return h.hexdigest()
