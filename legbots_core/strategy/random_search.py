"""Uniform random search on [0, 1]^d: the baseline every optimizer should beat.

Generation g's points are drawn from a generator derived from (seed, g) alone, so the search
is the same however it is interrupted; it learns nothing from the values.
"""

from __future__ import annotations

from collections.abc import Sequence

from legbots_core.strategy.base import Batched
from legbots_core.strategy.bipop import derived_rng

_PURPOSE_RANDOM_SEARCH = 4  # beside the BIPOP schedule's purposes 1-3


class RandomSearch(Batched):
    """Uniform samples, ``popsize`` per generation (x0 first when the settings give one)."""

    name = "random"

    def _sample(self, n: int, generation: int) -> list[tuple[float, ...]]:
        rng = derived_rng(self._settings.seed, generation, _PURPOSE_RANDOM_SEARCH)
        return [tuple(float(v) for v in row) for row in rng.random((n, self._settings.dimension))]

    def _learn(self, xs: Sequence[tuple[float, ...]], values: Sequence[tuple[float, ...]]
               ) -> None:
        pass
