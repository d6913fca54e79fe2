"""Optimizer name -> strategy class, and the one restore that reads every checkpoint.

The coordinator builds and restores strategies here only; ``[optimizer] name`` picks one
(:data:`legbots_core.strategy.settings.OPTIMIZERS`). Optuna is imported only when one of its
samplers is built.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from legbots_core.strategy.base import (
    JSON_MAGIC,
    Batched,
    SearchStrategy,
    read_json_checkpoint,
    settings_from,
)
from legbots_core.strategy.settings import OPTIMIZERS, StrategyError, StrategySettings

FACTORIES: Mapping[str, tuple[str, str]] = {
    "bipop": ("legbots_core.strategy.cmaes", "Strategy"),
    "tpe": ("legbots_core.strategy.optuna_samplers", "TPE"),
    "optuna-cmaes": ("legbots_core.strategy.optuna_samplers", "OptunaCmaEs"),
    "nsga2": ("legbots_core.strategy.optuna_samplers", "NSGA2"),
    "random": ("legbots_core.strategy.random_search", "RandomSearch"),
}
"""Optimizer name -> (module, class): one entry per name of OPTIMIZERS."""

assert tuple(FACTORIES) == OPTIMIZERS


def strategy_class(name: str) -> Any:
    """The class of optimizer ``name`` (its module imported now)."""
    if name not in FACTORIES:
        raise StrategyError(f"unknown optimizer {name!r}; known: {', '.join(FACTORIES)}")
    module, cls = FACTORIES[name]
    return getattr(importlib.import_module(module), cls)


def new_strategy(settings: StrategySettings) -> SearchStrategy:
    """A fresh strategy of ``settings.name``."""
    strategy: SearchStrategy = strategy_class(settings.name)(settings)
    return strategy


def restore_strategy(blob: bytes, expected: StrategySettings | None = None) -> SearchStrategy:
    """The strategy a checkpoint holds, of whichever optimizer wrote it.

    Args:
        blob: bytes of a strategy's ``checkpoint()``.
        expected: if given, the settings the checkpoint must have been made with.

    Raises:
        StrategyError: not a checkpoint, another version, other settings, or a replay that
            does not ask what was recorded.
    """
    if not blob.startswith(JSON_MAGIC):
        restored: SearchStrategy = strategy_class("bipop").restore(blob, expected=expected)
        return restored
    body = read_json_checkpoint(blob)
    try:
        settings = settings_from(body["settings"])
        cls = strategy_class(str(body["name"]))
    except (KeyError, TypeError) as e:
        raise StrategyError(f"corrupt strategy checkpoint: {e}") from None
    if expected is not None and settings != expected:
        raise StrategyError(f"the checkpoint was made with other strategy settings: "
                            f"{settings} (expected {expected})")
    if not issubclass(cls, Batched) or settings.name != body["name"]:
        raise StrategyError(f"corrupt strategy checkpoint: {body['name']!r}")
    strategy: SearchStrategy = cls.replay(settings, body.get("generations", []),
                                          body.get("budgets", ()))
    return strategy
