"""The artifact store: verified, atomically published, content-addressed payloads.

Layout under a root (local directory or fsspec URL)::

    objects/<aa>/<address>/manifest.json        written last; its presence = the artifact
    objects/<aa>/<address>/p<digest16>.zarr/...  the payload, a zarr 3 group
    quarantine/<address>.<ns>.<pid>/            corrupt artifacts moved aside
    tmp/                                        local builds before their rename
    runs/<run id>/                              run ledgers (:mod:`store.ledger`)
    stats/<host>-<pid>-<ns>.json                counters flushed by processes

The manifest records the artifact's kind, its canonical inputs (``key``), the
addresses it references, the size of every payload file and the payload
digest (:func:`store.payload.payload_digest`), plus a ``check`` digest of the
manifest itself. Every read recomputes both; a mismatch, a missing file or an
unreadable payload is reported (a warning on the ``legbots.store`` logger and
the ``corrupt`` counter), the artifact is quarantined and the read is a miss,
so a caller rebuilds and never uses a bad artifact.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from numpy.typing import NDArray

from legbots_core.cache import CacheError, CacheStats
from store import address as addr
from store import payload
from store.roots import FsspecRoot, LocalRoot, now, open_root

log = logging.getLogger("legbots.store")

MANIFEST = "manifest.json"
Payload = tuple[Mapping[str, Any], Mapping[str, NDArray[Any]], Sequence[str]]
"""What a builder returns: (attrs, arrays, referenced addresses)."""


class CorruptArtifact(CacheError):
    """An artifact failed verification."""


@dataclass(frozen=True, eq=False)
class Artifact:
    """A verified artifact as read from the store.

    Attributes:
        address: 64 lowercase hex.
        kind: ``part`` or ``robot``.
        key: the canonical inputs the address was computed from.
        attrs: JSON-native metadata of the payload.
        arrays: the payload's named arrays.
        refs: addresses of the artifacts it references.
        size: payload bytes.
    """

    address: str
    kind: str
    key: Mapping[str, Any]
    attrs: Mapping[str, Any]
    arrays: Mapping[str, NDArray[Any]]
    refs: tuple[str, ...]
    size: int


@dataclass(frozen=True)
class Entry:
    """One artifact in a listing (manifest only, payload not read).

    Attributes:
        address: 64 lowercase hex.
        kind: ``part`` or ``robot``.
        size: payload bytes.
        created_unix: when it was published, s since the epoch.
        refs: addresses of the artifacts it references.
        key: the canonical inputs the address was computed from.
    """

    address: str
    kind: str
    size: int
    created_unix: float
    refs: tuple[str, ...]
    key: Mapping[str, Any]


def object_prefix(address: str) -> str:
    """``objects/<aa>/<address>`` for a validated address."""
    a = addr.validate(address)
    return f"objects/{a[:2]}/{a}"


def _check(manifest: Mapping[str, Any]) -> str:
    return addr.digest({k: v for k, v in manifest.items() if k != "check"})


class Store:
    """A content-addressed artifact store over one root.

    Safe to share between threads; any number of processes may use one root.
    """

    def __init__(self, root: LocalRoot | FsspecRoot) -> None:
        self.root = root
        self._lock = threading.Lock()
        self._stats = CacheStats()
        self._started_ns = time.time_ns()

    @property
    def url(self) -> str:
        """The root's path or URL."""
        return self.root.url

    # -- counters ---------------------------------------------------------------------------

    def count(self, **deltas: float) -> None:
        """Add ``deltas`` to the counters (hits=1, build_s=0.3, ...)."""
        with self._lock:
            cur = self._stats
            self._stats = replace(cur, **{k: getattr(cur, k) + v for k, v in deltas.items()})

    def stats(self) -> CacheStats:
        """A snapshot of this process's counters."""
        with self._lock:
            return self._stats

    def flush_stats(self) -> None:
        """Write this process's counters to ``stats/`` (``legbots store info`` sums them)."""
        name = f"{socket.gethostname()}-{os.getpid()}-{self._started_ns}.json"
        self.root.write(f"stats/{name}", json.dumps(self.stats().as_dict()).encode())

    # -- reading ----------------------------------------------------------------------------

    def contains(self, address: str) -> bool:
        """Whether a manifest exists for ``address`` (not verified)."""
        return self.root.exists(f"{object_prefix(address)}/{MANIFEST}")

    def _manifest(self, address: str) -> tuple[dict[str, Any], int] | None:
        prefix = object_prefix(address)
        try:
            raw = self.root.read_many([f"{prefix}/{MANIFEST}"])[f"{prefix}/{MANIFEST}"]
        except FileNotFoundError:
            return None
        try:
            m = json.loads(raw)  # the key as a read gives it (JSON types, sorted)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CorruptArtifact(f"{address}: unreadable manifest ({e})") from e
        if not isinstance(m, dict) or m.get("check") != _check(m):
            raise CorruptArtifact(f"{address}: manifest check digest mismatch")
        if m.get("address") != address or m.get("format") != addr.FORMAT_VERSION:
            raise CorruptArtifact(f"{address}: manifest names another address or format")
        return m, len(raw)

    def _load(self, address: str) -> Artifact | None:
        """The verified artifact, None if absent; raises CorruptArtifact."""
        got = self._manifest(address)
        if got is None:
            return None
        m, nread = got
        prefix = f"{object_prefix(address)}/{m['payload']}"
        sizes: dict[str, int] = m["files"]
        try:
            raw = self.root.read_many([f"{prefix}/{rel}" for rel in sorted(sizes)])
        except FileNotFoundError as e:
            raise CorruptArtifact(f"{address}: payload file missing ({e})") from e
        files = {k[len(prefix) + 1:]: v for k, v in raw.items()}
        nread += sum(len(v) for v in files.values())
        self.count(bytes_read=nread)
        bad = sorted(k for k, v in files.items() if len(v) != sizes[k])
        if bad:
            raise CorruptArtifact(f"{address}: wrong size of payload file(s) {', '.join(bad)}")
        if payload.payload_digest(files) != m["digest"]:
            raise CorruptArtifact(f"{address}: payload digest mismatch")
        try:
            attrs, arrays = payload.decode(files)
        except CacheError as e:
            raise CorruptArtifact(f"{address}: {e}") from e
        return Artifact(address, m["kind"], m["key"], attrs, arrays, tuple(m["refs"]),
                        int(m["size"]))

    def get(self, address: str) -> Artifact | None:
        """The verified artifact at ``address``; None when absent or found corrupt.

        A corrupt or partial artifact is reported and quarantined, never returned.

        Raises:
            CacheError: ``address`` is not 64 lowercase hex.
        """
        try:
            return self._load(address)
        except CorruptArtifact as e:
            self.count(corrupt=1)
            log.warning("corrupt artifact quarantined: %s", e)
            self.quarantine(address)
            return None

    def verify(self, address: str) -> str | None:
        """None if ``address`` is present and valid, else what is wrong (nothing moved)."""
        try:
            art = self._load(address)
        except CorruptArtifact as e:
            return str(e)
        return None if art is not None else f"{address}: not in the store"

    def quarantine(self, address: str) -> bool:
        """Move the artifact aside into ``quarantine/`` (False if it was already gone)."""
        dest = f"quarantine/{addr.validate(address)}.{time.time_ns()}.{os.getpid()}"
        return self.root.move(object_prefix(address), dest, MANIFEST)

    def delete(self, address: str) -> None:
        """Remove the artifact (gc)."""
        self.root.remove(object_prefix(address))

    def entries(self, kind: str | None = None) -> Iterator[Entry]:
        """Every published artifact (of ``kind``), read from manifests, sorted by address.

        Unreadable manifests are skipped here (``verify`` reports them).
        """
        for shard in self.root.children("objects"):
            if len(shard) != 2:
                continue
            for name in self.root.children(f"objects/{shard}"):
                try:
                    got = self._manifest(addr.validate(name))
                except CacheError:
                    continue
                if got is None:
                    continue
                m = got[0]
                if kind is None or m["kind"] == kind:
                    yield Entry(name, m["kind"], int(m["size"]), float(m["created_unix"]),
                                tuple(m["refs"]), m["key"])

    def addresses(self) -> list[str]:
        """Every address with an object directory (valid or not)."""
        return [n for s in self.root.children("objects") if len(s) == 2
                for n in self.root.children(f"objects/{s}") if addr.is_address(n)]

    # -- writing ----------------------------------------------------------------------------

    def put(self, address: str, kind: str, key: Mapping[str, Any], attrs: Mapping[str, Any],
            arrays: Mapping[str, NDArray[Any]], refs: Sequence[str] = ()) -> bool:
        """Publish an artifact atomically; False if one already exists (nothing written).

        Raises:
            CacheError: bad address, kind, references or payload.
        """
        return self._put(address, kind, key, attrs, arrays, refs) is not None

    def _put(self, address: str, kind: str, key: Mapping[str, Any], attrs: Mapping[str, Any],
             arrays: Mapping[str, NDArray[Any]], refs: Sequence[str]
             ) -> tuple[bytes, dict[str, bytes]] | None:
        """:meth:`put`; (the manifest, the payload files) when this call published them."""
        prefix = object_prefix(address)
        if kind not in addr.KINDS:
            raise CacheError(f"unknown artifact kind {kind!r} (known: {', '.join(addr.KINDS)})")
        refs = tuple(addr.validate(r) for r in refs)
        files = payload.encode(attrs, arrays)
        digest = payload.payload_digest(files)
        pname = f"p{digest[:16]}.zarr"
        m: dict[str, Any] = {
            "format": addr.FORMAT_VERSION, "address": address, "kind": kind,
            "key": addr.canonical(dict(key)), "refs": list(refs), "payload": pname,
            "digest": digest, "files": {k: len(v) for k, v in sorted(files.items())},
            "size": sum(len(v) for v in files.values()), "created_unix": now(),
        }
        m["check"] = _check(m)
        raw = json.dumps(m, sort_keys=True, indent=1).encode()
        out = {f"{pname}/{k}": v for k, v in files.items()}
        out[MANIFEST] = raw
        if not self.root.publish(prefix, out, MANIFEST):
            return None
        self.count(bytes_written=m["size"] + len(raw))
        return raw, files

    def get_or_build(self, address: str, kind: str, key: Mapping[str, Any],
                     build: Callable[[], Payload]) -> Artifact:
        """Hit -> the stored artifact; miss (or corrupt) -> :meth:`build_and_put`."""
        art = self.get(address)
        if art is not None:
            self.count(hits=1)
            return art
        return self.build_and_put(address, kind, key, build)

    def build_and_put(self, address: str, kind: str, key: Mapping[str, Any],
                      build: Callable[[], Payload]) -> Artifact:
        """A miss: ``build()``, put (a no-op if the artifact exists), return the stored one.

        The artifact this call publishes is decoded from the bytes it wrote, not
        read back; one a concurrent builder published first is read (verified).

        Raises:
            CacheError: the published artifact cannot be read back.
        """
        t0 = time.perf_counter()
        attrs, arrays, refs = build()
        self.count(misses=1, build_s=time.perf_counter() - t0)
        ours = self._put(address, kind, key, attrs, arrays, refs)
        if ours is not None:  # what _load would return, from the bytes just written
            raw, files = ours
            m = json.loads(raw)  # the key as a read gives it (JSON types, sorted)
            decoded_attrs, decoded = payload.decode(files)
            return Artifact(address, kind, m["key"], decoded_attrs, decoded, tuple(m["refs"]),
                            int(m["size"]))
        again = self.get(address)
        if again is not None:  # a concurrent builder's copy, published first
            return again
        raise CacheError(f"{address}: published artifact cannot be read back")


def open_store(root: str | os.PathLike[str] | None = None,
               storage_options: Mapping[str, Any] | None = None) -> Store:
    """A :class:`Store` at ``root`` (see :func:`store.roots.open_root`)."""
    return Store(open_root(root, storage_options))
