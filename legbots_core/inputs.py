"""What any input may hold: strict TOML file reading and the limits every reader applies.

One home for the rules that every file and option goes through, so that the
experiment reader, the robot reader, the gait reader, the CLI and the zenoh hub
apply the same ones:

- a TOML file is UTF-8, valid TOML and nested at most :data:`MAX_DEPTH` levels
  (arrays and tables; deeper input is refused before anything recurses over it);
- an episode lasts at most :data:`MAX_DURATION_S` simulated seconds unless
  ``$LEGBOTS_MAX_DURATION_S`` raises the limit on purpose;
- a zenoh hub listens on loopback only unless ``$LEGBOTS_ZENOH_OPEN=1``;
- a seed is an integer in [0, :data:`MAX_SEED`].
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from legbots_core.errors import LegbotsError

MAX_DEPTH = 32
"""Deepest nesting of arrays and tables a TOML file may have (the shipped files use 4)."""
MAX_DURATION_S = 600.0
"""Longest episode, simulated s, unless ``$LEGBOTS_MAX_DURATION_S`` says otherwise."""
ENV_MAX_DURATION = "LEGBOTS_MAX_DURATION_S"
"""Environment variable raising (or lowering) :data:`MAX_DURATION_S`, in s."""
ENV_OPEN = "LEGBOTS_ZENOH_OPEN"
"""Set to 1 to let a hub listen beyond loopback (a deploy configuration opens it on purpose)."""
MAX_SEED = 2**63 - 1
"""Largest seed (a signed 64-bit integer, what every consumer of a seed can hold)."""


class InputFileError(LegbotsError):
    """A file cannot be read as TOML: unreadable, not UTF-8, invalid TOML or nested too deeply.

    Attributes:
        source: the file (or a label for text).
        reason: what is wrong.
        line: 1-based line of the problem, when known.
    """

    def __init__(self, source: str, reason: str, line: int | None = None) -> None:
        where = f"{source}:{line}" if line else source
        super().__init__(f"{where}: {reason}")
        self.source, self.reason, self.line = source, reason, line


def read_text(path: str | Path) -> str:
    """The text of a UTF-8 file.

    Raises:
        InputFileError: the file cannot be read or is not UTF-8 (with the line of the
            first bad byte).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputFileError(str(p), f"cannot read the file: {e.strerror or e}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise InputFileError(str(p), f"not a UTF-8 text file (byte 0x{data[e.start]:02x} at "
                                     f"offset {e.start})", line) from None


def _too_deep(value: Any) -> str | None:
    """The key path of the first value nested deeper than MAX_DEPTH, or None (iterative)."""
    stack: list[tuple[Any, str, int]] = [(value, "", 0)]
    while stack:
        v, path, depth = stack.pop()
        if depth > MAX_DEPTH:
            return path or "(top)"
        if isinstance(v, dict):
            stack.extend((item, f"{path}.{k}" if path else str(k), depth + 1)
                         for k, item in v.items())
        elif isinstance(v, list):
            stack.extend((item, f"{path}[{i}]", depth + 1) for i, item in enumerate(v))
    return None


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """Parse TOML text nested at most MAX_DEPTH levels.

    Raises:
        InputFileError: invalid TOML (with tomllib's line when it gives one) or too deep.
    """
    deep = f"nested deeper than {MAX_DEPTH} levels of arrays or tables"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = " ".join(str(e).split())
        m = re.search(r"\(at line (\d+), column \d+\)", msg)
        raise InputFileError(source, f"invalid TOML: {msg}",
                             int(m.group(1)) if m else None) from None
    except RecursionError:
        raise InputFileError(source, deep) from None
    where = _too_deep(data)
    if where is not None:
        raise InputFileError(source, f"{where}: {deep}")
    return data


def load_toml(path: str | Path) -> tuple[str, dict[str, Any]]:
    """The text and the parsed content of a TOML file.

    Raises:
        InputFileError: see :func:`read_text` and :func:`parse_toml`.
    """
    text = read_text(path)
    return text, parse_toml(text, str(path))


def max_duration_s(environ: Mapping[str, str] | None = None) -> float:
    """The longest episode allowed, s: ``$LEGBOTS_MAX_DURATION_S``, else MAX_DURATION_S.

    Raises:
        LegbotsError: the variable is not a finite positive number.
    """
    raw = (os.environ if environ is None else environ).get(ENV_MAX_DURATION, "").strip()
    if not raw:
        return MAX_DURATION_S
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise LegbotsError(f"${ENV_MAX_DURATION} = {raw!r}: expected a number of seconds > 0")
    return value


def check_duration(value: float, what: str = "duration") -> float:
    """``value`` if it is a finite episode length in (0, max_duration_s()].

    Raises:
        LegbotsError: non-finite, not positive or above the limit (the message says how
            to raise it).
    """
    limit = max_duration_s()
    if not (math.isfinite(value) and 0 < value <= limit):
        raise LegbotsError(f"{what} {value:g} s: expected a number of seconds in (0, "
                           f"{limit:g}] (set ${ENV_MAX_DURATION} to allow longer episodes)")
    return value


def check_seed(value: int, what: str = "seed") -> int:
    """``value`` if it is a seed in [0, MAX_SEED].

    Raises:
        LegbotsError: outside that range.
    """
    if not 0 <= value <= MAX_SEED:
        raise LegbotsError(f"{what} {value}: expected an integer in [0, 2**63 - 1]")
    return value


def is_loopback(ep: str) -> bool:
    """True for ``tcp/127.x.x.x:PORT``, ``tcp/localhost:PORT`` and ``tcp/[::1]:PORT``."""
    host = ep.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host == "localhost" or host == "::1" or host.startswith("127.")


def listen_refusal(ep: str, environ: Mapping[str, str] | None = None) -> str | None:
    """Why a hub must not listen on ``ep`` (not loopback, not opened on purpose), or None."""
    if is_loopback(ep) or (os.environ if environ is None else environ).get(ENV_OPEN) == "1":
        return None
    return (f"{ep} is not a loopback address (set {ENV_OPEN}=1 to open the stream to other "
            "machines on purpose)")


def load_gait_file(path: str | Path) -> dict[str, float]:
    """Gait parameters from a TOML file: ``name = number`` at the top or under ``[gait]``.

    The names are checked against the robot's gait space when the gait is built
    (:func:`legbots_core.gait.gait_from_values`).

    Raises:
        InputFileError: unreadable file, not UTF-8, invalid TOML, or a value that is not
            a finite number (the message names the file and the key).
    """
    _, data = load_toml(path)
    table = data["gait"] if isinstance(data.get("gait"), dict) else data
    prefix = "gait." if table is not data else ""
    out: dict[str, float] = {}
    for key, value in table.items():
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        number = float(value) if ok and abs(value) < 1e308 else math.inf
        if not (ok and math.isfinite(number)):
            raise InputFileError(str(path), f"{prefix}{key}: expected a finite number, got "
                                            f"{value!r}"[:200])
        out[key] = number
    return out


MIN_PITCH_MM = 0.25
"""Finest voxel grid a command line may ask for, mm (a 150 mm part at 0.25 mm is 2e8 voxels)."""
MAX_PITCH_MM = 50.0
"""Coarsest voxel grid, mm (a part a few voxels wide has no meaningful mass)."""


def check_pitch(value: float, what: str = "--pitch") -> float:
    """``value`` if it is a voxel pitch in [MIN_PITCH_MM, MAX_PITCH_MM] (NaN is not).

    Raises:
        LegbotsError: outside that range (a finer grid does not fit in memory).
    """
    if not MIN_PITCH_MM <= value <= MAX_PITCH_MM:
        raise LegbotsError(f"{what} {value:g}: expected a voxel pitch in [{MIN_PITCH_MM:g}, "
                           f"{MAX_PITCH_MM:g}] mm")
    return value
