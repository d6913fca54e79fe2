"""The strategy interface the coordinator drives, and the generation loop of the optimizers
that are not legbots' own BIPOP CMA-ES.

:class:`SearchStrategy` is what :class:`services.coordinator.Coordinator` calls: ``ask`` a
generation, ``tell`` it once, ``checkpoint`` after it, ``restore`` on resume, until
``finished``. :class:`legbots_core.strategy.cmaes.Strategy` (BIPOP) is one implementation;
:class:`Batched` is the others' common part: generations of ``popsize`` candidates (the last
one cut to the budget), content ids, the best, the status, and checkpoints that are not
pickles but data: the told values of every generation, restored by replaying them from the
seed (asking is deterministic), with a digest of every asked generation that the replay must
reproduce exactly (or the restore is refused: another library version samples otherwise).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import asdict, replace
from typing import Any, ClassVar, Final, Protocol, TypeVar

import numpy as np

from legbots_core.strategy.settings import (
    Candidate,
    StrategyError,
    StrategySettings,
    StrategyStatus,
    TellError,
)

Told = float | Sequence[float]
"""What a candidate is told: its value (minimized), or one value per objective."""

JSON_MAGIC: Final = b"LEGBOTS-STRATEGY-JSON\n"
"""Header of a data checkpoint (:class:`Batched`); a BIPOP checkpoint has its own."""

JSON_VERSION: Final = 1

_ID = re.compile(r"r000\.default\.g(\d{4})\.(?:x0|c\d{3})")

X0_INDEX: Final = -1  # the same as legbots_core.strategy.cmaes.X0_INDEX (no pycma here)


class SearchStrategy(Protocol):
    """An optimizer on [0, 1]^d with ask/tell and exact checkpoints."""

    @property
    def settings(self) -> StrategySettings: ...

    @property
    def finished(self) -> bool: ...

    @property
    def status(self) -> StrategyStatus: ...

    def ask(self) -> list[Candidate]: ...

    def tell(self, results: Mapping[str, Told]) -> None: ...

    def checkpoint(self) -> bytes: ...

    def extend_budget(self, max_evaluations: int) -> None: ...


def candidate_id(generation: int, index: int) -> str:
    """``r000.default.g{generation:04d}.{c{index:03d}|x0}`` (one run; BIPOP's id form)."""
    tail = "x0" if index == X0_INDEX else f"c{index:03d}"
    return f"r000.default.g{generation:04d}.{tail}"


def settings_dict(s: StrategySettings) -> dict[str, Any]:
    """The settings, JSON-native (x0 as a list)."""
    return {**asdict(s), "x0": None if s.x0 is None else list(s.x0)}


def settings_from(d: Mapping[str, Any]) -> StrategySettings:
    """Inverse of :func:`settings_dict`."""
    x0 = d.get("x0")
    return StrategySettings(**{**d, "x0": None if x0 is None else tuple(x0)})


def generation_digest(candidates: Sequence[Candidate]) -> str:
    """sha256 of a generation's ids and vectors (the float64 bits, not their text)."""
    h = hashlib.sha256()
    for c in candidates:
        h.update(c.id.encode())
        h.update(struct.pack(f"<{len(c.x)}d", *c.x))
    return h.hexdigest()


S = TypeVar("S", bound="Batched")


class Batched:
    """Generations of ``resolved_popsize`` candidates until ``max_evaluations``.

    Subclasses sample (:meth:`_sample`) and learn (:meth:`_learn`); this class keeps ids, the
    budget, the best, the told history and the checkpoints. Generation 0 starts with x0 when
    the settings give one and :attr:`starts_at_x0` (its id ends in ``x0``).
    """

    name: ClassVar[str]
    starts_at_x0: ClassVar[bool] = True

    def __init__(self, settings: StrategySettings) -> None:
        if settings.name != self.name:
            raise StrategyError(f"settings of {settings.name}, not of {self.name}")
        assert settings.max_evaluations is not None  # StrategySettings requires it
        self._settings = settings
        self._generation = 0
        self._evaluations = 0
        self._pending: tuple[Candidate, ...] | None = None
        self._history: list[tuple[str, list[list[float]]]] = []  # (digest, told values)
        self._best: tuple[tuple[float, ...], float] | None = None
        self._budgets: list[tuple[int, int]] = [(0, self._budget)]  # (generation, budget)

    # ------------------------------------------------------------ subclasses
    def _sample(self, n: int, generation: int) -> list[tuple[float, ...]]:
        """n new points in [0, 1]^d for ``generation`` (deterministic from the state)."""
        raise NotImplementedError

    def _learn(self, xs: Sequence[tuple[float, ...]], values: Sequence[tuple[float, ...]]
               ) -> None:
        """Take the values (one tuple per point, minimized) of the points last sampled."""
        raise NotImplementedError

    # ------------------------------------------------------------ properties
    @property
    def _budget(self) -> int:
        """The evaluation budget (the settings', which every strategy but BIPOP requires)."""
        assert self._settings.max_evaluations is not None
        return self._settings.max_evaluations

    @property
    def settings(self) -> StrategySettings:
        """The frozen settings this strategy was built with."""
        return self._settings

    @property
    def finished(self) -> bool:
        """True once the evaluation budget is spent."""
        return self._evaluations >= self._budget

    @property
    def status(self) -> StrategyStatus:
        """A frozen snapshot (best_f: the first objective's best)."""
        best_x, best_f = self._best if self._best is not None else (None, math.inf)
        return StrategyStatus(run=0, regime="default", large_restart=0,
                              popsize=self._settings.resolved_popsize,
                              generation=self._generation, sigma=0.0, best_x=best_x,
                              best_f=best_f, evaluations=self._evaluations,
                              finished=self.finished, pending=self._pending is not None)

    # -------------------------------------------------------------- ask/tell
    def ask(self) -> list[Candidate]:
        """The next generation (the pending one again if not told yet).

        Raises:
            StrategyError: the strategy is finished.
        """
        if self._pending is not None:
            return list(self._pending)
        if self.finished:
            raise StrategyError("the strategy is finished; nothing to ask")
        n = min(self._settings.resolved_popsize, self._budget - self._evaluations)
        g = self._generation
        cands: list[Candidate] = []
        x0 = self._settings.x0
        if g == 0 and x0 is not None and self.starts_at_x0:
            cands.append(Candidate(candidate_id(g, X0_INDEX), x0, 0, "default", g, X0_INDEX))
            n -= 1
        xs = self._sample(n, g) if n > 0 else []
        for i, x in enumerate(xs):
            inside = tuple(min(1.0, max(0.0, float(v))) for v in x)
            cands.append(Candidate(candidate_id(g, i), inside, 0, "default", g, i))
        self._pending = tuple(cands)
        return cands

    def tell(self, results: Mapping[str, Told]) -> None:
        """Give the values of every candidate of the pending generation, once.

        Args:
            results: candidate id -> finite value, or a sequence of ``objectives`` finite
                values (minimized), exactly the ids of the pending generation.

        Raises:
            TellError: nothing pending, a missing, unknown or already told id, or a value
                that is not finite or has the wrong number of objectives.
        """
        pending = self._pending
        expected = [] if pending is None else [c.id for c in pending]
        unknown = sorted(set(results) - set(expected))
        told = [k for k in unknown if self._already_told(k)]
        if told:
            raise TellError(f"candidate(s) already told: {told}")
        if pending is None:
            raise TellError("no generation is pending: call ask() before tell()")
        if unknown:
            raise TellError(f"unknown candidate id(s) {unknown}; the pending generation is "
                            f"g{self._generation:04d}")
        missing = [k for k in expected if k not in results]
        if missing:
            raise TellError(f"missing value(s) for {len(missing)} candidate(s): {missing}; tell "
                            "all candidates of a generation at once")
        values = [self._vector(k, results[k]) for k in expected]
        self._learn([c.x for c in pending], values)
        self._history.append((generation_digest(pending), [list(v) for v in values]))
        for c, v in zip(pending, values, strict=True):
            if self._best is None or v[0] < self._best[1]:
                self._best = (c.x, v[0])
        self._evaluations += len(pending)
        self._generation += 1
        self._pending = None

    def _already_told(self, key: str) -> bool:
        m = _ID.fullmatch(key)
        return m is not None and int(m.group(1)) < self._generation

    def _vector(self, key: str, value: Told) -> tuple[float, ...]:
        k = self._settings.objectives
        if isinstance(value, bool):
            raise TellError(f"value of {key} is not a number: {value!r}")
        if isinstance(value, int | float | np.floating | np.integer):
            vector: tuple[float, ...] = (float(value),)
        elif isinstance(value, Sequence) and not isinstance(value, str):
            vector = tuple(float(v) for v in value)
        else:
            raise TellError(f"value of {key} is not a number: {value!r}")
        if len(vector) != k:
            raise TellError(f"value of {key} has {len(vector)} objective(s), the strategy "
                            f"optimizes {k}")
        if not all(math.isfinite(v) for v in vector):
            raise TellError(f"value of {key} is {vector}: tell a failure its penalty "
                            "(scores.penalty)")
        return vector

    def extend_budget(self, max_evaluations: int) -> None:
        """Raise the evaluation budget to ``max_evaluations`` (a run continued): the search
        goes on from where it stands, as if the budget had been larger from the start
        except for a last generation the smaller budget cut short.

        Raises:
            StrategyError: a budget that is not larger, or a generation asked and not told.
        """
        if max_evaluations <= self._budget:
            raise StrategyError(f"the budget can only grow: {self._budget} -> "
                                f"{max_evaluations}")
        if self._pending is not None:
            raise StrategyError("a generation is pending: tell it before extending the budget")
        self._settings = replace(self._settings, max_evaluations=max_evaluations)
        self._budgets.append((self._generation, max_evaluations))

    # ----------------------------------------------------------- checkpoints
    def checkpoint(self) -> bytes:
        """The state as data: header, then JSON of the settings and the told history
        (JSON keeps every float exactly). A pending generation is not in it: the restored
        strategy asks it again, the same."""
        body = {"version": JSON_VERSION, "name": self.name,
                "settings": settings_dict(self._settings),
                "generations": [{"digest": d, "values": v} for d, v in self._history],
                "budgets": [list(b) for b in self._budgets]}
        return JSON_MAGIC + json.dumps(body, sort_keys=True, allow_nan=False).encode()

    @classmethod
    def replay(cls: type[S], settings: StrategySettings,
               generations: Sequence[Mapping[str, Any]],
               budgets: Sequence[Sequence[int]] = ()) -> S:
        """A fresh strategy asked and told ``generations`` again (each ``digest``, ``values``),
        its budget raised where ``budgets`` ((generation, budget) pairs, the first the
        initial budget) says.

        Raises:
            StrategyError: a replayed generation is not the one recorded.
        """
        changes = [(int(g), int(b)) for g, b in budgets] or [(0, settings.max_evaluations or 0)]
        s = cls(replace(settings, max_evaluations=changes[0][1]))
        changes.pop(0)
        for g, rec in enumerate([*generations, None]):
            while changes and changes[0][0] == g:
                s.extend_budget(changes.pop(0)[1])
            if rec is None:
                break
            if s.finished:
                raise StrategyError(f"the checkpoint has more generations than the budget "
                                    f"allows ({g} replayed)")
            cands = s.ask()
            if generation_digest(cands) != rec["digest"]:
                raise StrategyError(f"{cls.name} checkpoint: generation {g} is asked otherwise "
                                    "than it was recorded (another library version?)")
            values = rec["values"]
            if len(values) != len(cands):
                raise StrategyError(f"{cls.name} checkpoint: generation {g} has "
                                    f"{len(values)} values for {len(cands)} candidates")
            s.tell({c.id: tuple(v) for c, v in zip(cands, values, strict=True)})
        return s


def read_json_checkpoint(blob: bytes) -> dict[str, Any]:
    """The body of a data checkpoint.

    Raises:
        StrategyError: not one, or another version.
    """
    if not blob.startswith(JSON_MAGIC):
        raise StrategyError("not a legbots strategy checkpoint")
    try:
        body: dict[str, Any] = json.loads(blob[len(JSON_MAGIC):])
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise StrategyError(f"corrupt strategy checkpoint: {e}") from None
    if body.get("version") != JSON_VERSION:
        raise StrategyError(f"strategy checkpoint version {body.get('version')}; this legbots "
                            f"reads version {JSON_VERSION}")
    return body
