"""Content addresses: sha256 of a canonical encoding of an artifact's inputs.

The encoding is JSON with sorted keys, no whitespace, UTF-8, and canonical
numbers: a float with an integral value below 2**53 is written as an integer
(``30.0`` -> ``30``), any other float by its shortest round-trip ``repr``
(identical on every IEEE-754 machine); NaN and infinities are rejected. So the
same inputs give the same address in any process on any machine.

A part's inputs are the kind, the format version, the component's name and
source digest, the solid's name, the component's parameters **quantized** by
:meth:`~legbots_core.component.Component.resolve` (whole mm, whole degrees
unless a parameter declares a finer quantum) and the compile settings (voxel
pitch, retraction, circle segments) with a digest of the core's compiler sources
(meshing, voxels, mass properties). A bought model's address is its content in its own
frame instead (:func:`solid_address`). A parameter moved by 0.4 mm therefore
keeps its address and one moved by 0.6 mm changes it.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping
from typing import Any

from legbots_core.cache import CacheError
from legbots_core.component import Component, Model, Solid
from legbots_core.geometry import csg
from legbots_core.solid import CompileSettings, compile_digest, split_placement

FORMAT_VERSION = 2
"""Bumped whenever the payload layout or the meaning of an input changes."""

KINDS = ("part", "robot")
"""Artifact kinds."""

_ADDRESS = re.compile(r"[0-9a-f]{64}")
_MAX_EXACT = 2.0**53


def canonical(value: Any) -> Any:
    """``value`` with numbers canonical and containers as plain dicts/lists.

    Raises:
        CacheError: NaN, infinity, a non-string key or a type JSON cannot hold.
    """
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise CacheError(f"cannot address a non-finite number ({value!r})")
        if value == int(value) and abs(value) < _MAX_EXACT:
            return int(value)
        return value
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise CacheError(f"address keys must be strings, got {k!r}")
            out[k] = canonical(v)
        return out
    if isinstance(value, list | tuple):
        return [canonical(v) for v in value]
    item = getattr(value, "item", None)  # numpy scalars
    if callable(item):
        return canonical(item())
    raise CacheError(f"cannot address a value of type {type(value).__name__}")


def encode(value: Any) -> bytes:
    """The canonical UTF-8 JSON bytes of ``value``."""
    return json.dumps(canonical(value), sort_keys=True, separators=(",", ":"),
                      ensure_ascii=False, allow_nan=False).encode()


def digest(value: Any) -> str:
    """sha256 (64 lowercase hex) of :func:`encode`."""
    return hashlib.sha256(encode(value)).hexdigest()


def is_address(text: str) -> bool:
    """Whether ``text`` is 64 lowercase hex digits."""
    return isinstance(text, str) and _ADDRESS.fullmatch(text) is not None


def validate(address: str) -> str:
    """``address`` if it is 64 lowercase hex digits (checked before any path is built).

    Raises:
        CacheError: anything else (path separators, dots, upper case, wrong length).
    """
    if not is_address(address):
        shown = address if isinstance(address, str) and len(address) <= 80 else repr(address)[:80]
        raise CacheError(f"invalid address {shown!r}: expected 64 lowercase hex digits")
    return address


def settings_key(settings: CompileSettings) -> dict[str, Any]:
    """The compile settings that enter an address, and the compiler's source digest."""
    return {"voxel_pitch_mm": settings.voxel_pitch_mm, "retraction_mm": settings.retraction_mm,
            "circular_segments": settings.mesh.circular_segments,
            "column_samples": settings.column_samples, "compiler": compile_digest()}


def part_key(component: Component, values: Mapping[str, float] | None, solid_name: str,
             settings: CompileSettings) -> dict[str, Any]:
    """Everything that determines one compiled solid, canonical.

    Raises:
        ComponentError: bad parameters (unknown, out of range, not finite).
    """
    key: dict[str, Any] = canonical({
        "kind": "part",
        "format": FORMAT_VERSION,
        "component": component.name,
        "source": component.source_digest(),
        "solid": solid_name,
        "params": component.resolve(values),
        "settings": settings_key(settings),
    })
    return key


def part_address(component: Component, values: Mapping[str, float] | None, solid_name: str,
                 settings: CompileSettings) -> str:
    """The address of one compiled solid (see :func:`part_key`)."""
    return digest(part_key(component, values, solid_name, settings))


def solid_key(solid: Solid, settings: CompileSettings) -> dict[str, Any]:
    """Everything that determines one compiled solid, read from the solid itself.

    The alternative to :func:`part_key` for callers that hold a solid but not
    the component and parameters that built it (a ``compile_fn`` hook): the
    solid's whole CSG tree, name, density or mass and the settings. A change
    anywhere in the code that builds the tree (also in modules the component
    imports) changes the tree and so the address; the price is building the
    tree before every lookup. Floats are rounded to ``csg.SHAPE_DECIMALS``.
    """
    key: dict[str, Any] = canonical({"kind": "part", "format": FORMAT_VERSION,
                                     "tree": csg.as_data(solid),
                                     "settings": settings_key(settings)})
    return key


def solid_store_key(component: Component | None, values: Mapping[str, float] | None,
                    solid: Solid, settings: CompileSettings) -> dict[str, Any]:
    """The key the store keeps ``solid`` (of ``component`` built at ``values``) under.

    A printed part: :func:`part_key` (its component's name, source and rounded
    parameters), or its content (:func:`solid_key`) when no component is given. A
    bought model: the content of the model in its own frame (:func:`solid_key` of
    :func:`legbots_core.solid.split_placement`'s model), so that every placement of
    one XL-320, in any component, is one artifact.
    """
    if isinstance(solid, Model) or component is None:
        return dict(_content_key(solid, settings)[0])
    return part_key(component, values, solid.name, settings)


def solid_address(component: Component | None, values: Mapping[str, float] | None,
                  solid: Solid, settings: CompileSettings) -> str:
    """The address of :func:`solid_store_key`."""
    if isinstance(solid, Model) or component is None:
        return _content_key(solid, settings)[1]
    return digest(part_key(component, values, solid.name, settings))


_CONTENT_KEYS: dict[tuple[str, CompileSettings], tuple[dict[str, Any], str]] = {}
"""(``repr`` of a solid, settings) -> its content key and address."""
_CONTENT_ENTRIES = 512


def _content_key(solid: Solid, settings: CompileSettings) -> tuple[dict[str, Any], str]:
    """(:func:`solid_key` of the solid in its own frame, its address), memoized.

    A model's key is its whole tree: serializing it costs about 0.5 ms, and every
    candidate of an optimizer looks the same servos up several times. The memo is
    keyed by the solid's ``repr``, which names every field with its exact value and
    type (so equal reprs have equal keys) and by the (frozen) settings; the
    compiler digest in the key is fixed for the process. Callers get a copy of the
    key's top level; the tree inside is shared and never modified.
    """
    memo = (repr(solid), settings)
    got = _CONTENT_KEYS.get(memo)
    if got is None:
        own = split_placement(solid)[0] if isinstance(solid, Model) else solid
        key = solid_key(own, settings)
        got = (key, digest(key))
        if len(_CONTENT_KEYS) >= _CONTENT_ENTRIES:
            _CONTENT_KEYS.clear()
        _CONTENT_KEYS[memo] = got
    return got


def robot_key(key: Mapping[str, Any]) -> dict[str, Any]:
    """A robot's canonical inputs: the compiler's JSON-native ``key`` under kind and format.

    The robot compiler decides what ``key`` holds; it should contain the robot's
    name and source digest, its quantized robot-level parameters, the settings
    and the addresses of the parts it uses (so the tree is a Merkle tree).
    """
    out: dict[str, Any] = canonical({"kind": "robot", "format": FORMAT_VERSION, "key": dict(key)})
    return out


def robot_address(key: Mapping[str, Any]) -> str:
    """The address of the robot identified by ``key`` (see :func:`robot_key`)."""
    return digest(robot_key(key))
