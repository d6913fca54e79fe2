"""Store roots: a local directory or any fsspec URL, behind one small interface.

Keys are ``/``-separated paths relative to the root, built only from validated
addresses and fixed names (never from raw user input).

Publishing is what makes artifacts atomic:

- :class:`LocalRoot` writes every file of an artifact into a fresh directory
  under ``tmp/`` and renames it into place. ``rename`` of a directory onto an
  existing non-empty one fails, so of several concurrent builders exactly one
  publishes and the others discard their copy; a builder killed mid-write
  leaves only a ``tmp/`` directory that no reader looks at (``gc`` removes it).
- :class:`FsspecRoot` (S3, GCS, a shared filesystem through fsspec...) writes
  the payload objects first and the manifest object last. Readers only
  consider artifacts whose manifest exists, and each object PUT is atomic, so
  a reader never sees a partial artifact.
"""

from __future__ import annotations

import errno
import functools
import json
import os
import secrets
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, ParamSpec, Protocol, TypeVar

import fsspec  # type: ignore[import-untyped]

from legbots_core.cache import CacheError

ENV_ROOT = "LEGBOTS_STORE"
"""Environment variable naming the root (a path or an fsspec URL)."""
ENV_OPTIONS = "LEGBOTS_STORE_OPTIONS"
"""Environment variable holding fsspec storage options as JSON, for example
``{"client_kwargs": {"endpoint_url": "http://127.0.0.1:9000"}}`` for S3."""


P = ParamSpec("P")
R = TypeVar("R")


def default_root() -> Path:
    """``$XDG_CACHE_HOME/legbots/store``, else ``~/.cache/legbots/store``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "legbots" / "store"


class Root(Protocol):
    """What the store needs from a root."""

    url: str
    local: Path | None

    def read_many(self, keys: list[str]) -> dict[str, bytes]:
        """The bytes of every key (FileNotFoundError if one is missing)."""
        ...

    def exists(self, key: str) -> bool:
        """Whether ``key`` is a file."""
        ...

    def publish(self, prefix: str, files: Mapping[str, bytes], last: str) -> bool:
        """Atomically create ``prefix/`` holding ``files`` (``last`` written last).

        Returns False, writing nothing visible, when ``prefix/last`` already exists.
        """
        ...

    def children(self, prefix: str) -> list[str]:
        """Names directly under ``prefix`` (empty if it does not exist)."""
        ...

    def move(self, prefix: str, dest: str, first: str) -> bool:
        """Move the tree ``prefix`` to ``dest``, ``first`` before the rest (False if gone)."""
        ...

    def remove(self, prefix: str) -> None:
        """Delete the tree ``prefix`` if it exists."""
        ...

    def size(self, prefix: str) -> int:
        """Total bytes under ``prefix``."""
        ...

    def write(self, key: str, data: bytes) -> None:
        """Write one small file atomically (replacing it)."""
        ...


class LocalRoot:
    """A root on the local filesystem (or a POSIX shared filesystem)."""

    def __init__(self, path: Path) -> None:
        self.local = path.expanduser().resolve()
        self.url = str(self.local)

    def _p(self, key: str) -> Path:
        """The path of ``key``; keys never leave the root (a crafted manifest naming
        ``../x`` is refused, not followed)."""
        parts = key.split("/")
        if key.startswith("/") or any(p in ("", ".", "..") for p in parts):
            raise CacheError(f"store key {key!r} is not a plain relative path")
        return self.local / key

    def read_many(self, keys: list[str]) -> dict[str, bytes]:
        """See :class:`Root`."""
        return {k: self._p(k).read_bytes() for k in keys}

    def exists(self, key: str) -> bool:
        """See :class:`Root`."""
        return self._p(key).is_file()

    def publish(self, prefix: str, files: Mapping[str, bytes], last: str) -> bool:
        """See :class:`Root` (write into ``tmp/``, then one ``rename``)."""
        final = self._p(prefix)
        if (final / last).is_file():
            return False
        tmp = self.local / "tmp" / f"{final.name}.{os.getpid()}.{secrets.token_hex(6)}"
        try:
            for rel in files:
                if rel != last:
                    _write_file(tmp / rel, files[rel])
            _write_file(tmp / last, files[last])
            final.parent.mkdir(parents=True, exist_ok=True)
            if self._rename(tmp, final):
                return True
            if (final / last).is_file():
                return False  # a concurrent builder won
            # Debris without a manifest (a hand-deleted one): never a write in
            # progress, as those live in tmp/. Move it aside and publish.
            debris = self.local / "quarantine" / f"{final.name}.debris.{secrets.token_hex(6)}"
            debris.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.rename(final, debris)
            except FileNotFoundError:
                pass
            return self._rename(tmp, final)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    @staticmethod
    def _rename(src: Path, dst: Path) -> bool:
        """``rename`` a directory onto ``dst``; False if ``dst`` is a non-empty directory."""
        try:
            os.rename(src, dst)
        except OSError as e:
            if e.errno in (errno.ENOTEMPTY, errno.EEXIST):
                return False
            raise
        return True

    def children(self, prefix: str) -> list[str]:
        """See :class:`Root`."""
        try:
            return sorted(e.name for e in os.scandir(self._p(prefix)))
        except FileNotFoundError:
            return []

    def move(self, prefix: str, dest: str, first: str) -> bool:
        """See :class:`Root` (one ``rename``)."""
        target = self._p(dest)
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(self._p(prefix), target)
        except FileNotFoundError:
            return False
        return True

    def remove(self, prefix: str) -> None:
        """See :class:`Root`."""
        p = self._p(prefix)
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        elif p.exists():
            p.unlink()

    def size(self, prefix: str) -> int:
        """See :class:`Root`."""
        total = 0
        for dirpath, _dirs, names in os.walk(self._p(prefix)):
            for n in names:
                try:
                    total += os.path.getsize(os.path.join(dirpath, n))
                except FileNotFoundError:
                    pass
        return total

    def mtime(self, prefix: str) -> float:
        """Modification time of ``prefix``, s since the epoch (0 if missing)."""
        try:
            return self._p(prefix).stat().st_mtime
        except FileNotFoundError:
            return 0.0

    def write(self, key: str, data: bytes) -> None:
        """See :class:`Root` (temp file + rename)."""
        p = self._p(key)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}.partial")
        tmp.write_bytes(data)
        os.replace(tmp, p)


def _io(fn: Callable[P, R]) -> Callable[P, R]:
    """Report a remote root's failures (credentials, network, permissions) as CacheError.

    FileNotFoundError passes through: the store reads it as "absent".
    """

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return fn(*args, **kwargs)
        except (FileNotFoundError, CacheError):
            raise
        except Exception as e:  # any backend failure, chained for debugging
            root = args[0]
            raise CacheError(f"store root {getattr(root, 'url', '?')}: "
                             f"{type(e).__name__}: {e}") from e

    return wrapper


class FsspecRoot:
    """A root at any fsspec URL (``s3://bucket/prefix``, ``memory://x``...)."""

    def __init__(self, url: str, storage_options: Mapping[str, Any] | None = None) -> None:
        self.url = url.rstrip("/")
        self.local = None
        opts = dict(storage_options or {})
        try:
            fs, path = fsspec.core.url_to_fs(self.url, **opts)
        except (ImportError, ValueError) as e:
            raise CacheError(f"store root {url!r}: {e} (an S3 root needs `pip install s3fs`)"
                             ) from e
        self.fs = fs
        self.base = str(path).rstrip("/")

    def _p(self, key: str) -> str:
        return f"{self.base}/{key}"

    @_io
    def read_many(self, keys: list[str]) -> dict[str, bytes]:
        """See :class:`Root`."""
        if not keys:
            return {}
        paths = [self._p(k) for k in keys]
        got = self.fs.cat(paths, on_error="raise")
        if not isinstance(got, dict):  # one path: fsspec returns the bytes
            got = {paths[0]: got}
        by_path = {self.fs._strip_protocol(p): v for p, v in got.items()}
        return {k: bytes(by_path[self.fs._strip_protocol(p)]) for k, p in zip(keys, paths,
                                                                              strict=True)}

    @_io
    def exists(self, key: str) -> bool:
        """See :class:`Root`."""
        self.fs.invalidate_cache()
        return bool(self.fs.isfile(self._p(key)))

    @_io
    def publish(self, prefix: str, files: Mapping[str, bytes], last: str) -> bool:
        """See :class:`Root` (payload objects first, the manifest object last)."""
        if self.exists(f"{prefix}/{last}"):
            return False
        rest = {self._p(f"{prefix}/{k}"): files[k] for k in files if k != last}
        if rest:
            self.fs.pipe(rest)
        self.fs.pipe_file(self._p(f"{prefix}/{last}"), files[last])
        self.fs.invalidate_cache()
        return True

    @_io
    def children(self, prefix: str) -> list[str]:
        """See :class:`Root`."""
        self.fs.invalidate_cache()
        try:
            entries = self.fs.ls(self._p(prefix), detail=False)
        except FileNotFoundError:
            return []
        return sorted(str(e).rstrip("/").rsplit("/", 1)[-1] for e in entries)

    @_io
    def move(self, prefix: str, dest: str, first: str) -> bool:
        """See :class:`Root` (``first``, the manifest, is moved before the rest)."""
        src_first = self._p(f"{prefix}/{first}")
        try:
            data = self.fs.cat_file(src_first)
        except FileNotFoundError:
            return False
        self.fs.pipe_file(self._p(f"{dest}/{first}"), data)
        self.fs.rm_file(src_first)
        self.fs.invalidate_cache()
        for path in self.fs.find(self._p(prefix)):
            rel = str(path)[len(self._p(prefix)) + 1:]
            self.fs.pipe_file(self._p(f"{dest}/{rel}"), self.fs.cat_file(path))
        self.remove(prefix)
        return True

    @_io
    def remove(self, prefix: str) -> None:
        """See :class:`Root`."""
        self.fs.invalidate_cache()
        paths = self.fs.find(self._p(prefix))
        if paths:
            self.fs.rm(paths)
        self.fs.invalidate_cache()

    @_io
    def size(self, prefix: str) -> int:
        """See :class:`Root`."""
        self.fs.invalidate_cache()
        return int(sum(self.fs.du(self._p(prefix), total=False).values())) if self.fs.exists(
            self._p(prefix)) else 0

    def mtime(self, prefix: str) -> float:
        """Unknown on object stores: 0 (gc by age uses the manifest's ``created_unix``)."""
        return 0.0

    @_io
    def write(self, key: str, data: bytes) -> None:
        """See :class:`Root` (one object PUT)."""
        self.fs.pipe_file(self._p(key), data)


def _write_file(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def open_root(root: str | os.PathLike[str] | None = None,
              storage_options: Mapping[str, Any] | None = None) -> LocalRoot | FsspecRoot:
    """The root named by ``root``, else ``$LEGBOTS_STORE``, else :func:`default_root`.

    A plain path or a ``file://`` URL gives a :class:`LocalRoot`; any other URL an
    :class:`FsspecRoot` with ``storage_options`` (default: ``$LEGBOTS_STORE_OPTIONS``).

    Raises:
        CacheError: malformed storage options or an unusable URL.
    """
    spec = str(root) if root is not None else os.environ.get(ENV_ROOT) or str(default_root())
    if spec.startswith("file://"):
        spec = spec[len("file://"):]
    if "://" not in spec:
        return LocalRoot(Path(spec))
    if storage_options is None:
        raw = os.environ.get(ENV_OPTIONS, "")
        try:
            storage_options = json.loads(raw) if raw else {}
        except json.JSONDecodeError as e:
            raise CacheError(f"{ENV_OPTIONS} is not valid JSON: {e}") from e
        if not isinstance(storage_options, dict):
            raise CacheError(f"{ENV_OPTIONS} must hold a JSON object")
    return FsspecRoot(spec, storage_options)


def now() -> float:
    """Wall-clock time, s since the epoch (artifact creation times, gc by age)."""
    return time.time()
