"""The optimizers: ask/tell on [0, 1]^d behind one interface; legbots' BIPOP CMA-ES and
Optuna's samplers (pycma and Optuna are imported in this package and nowhere else).

- :mod:`~legbots_core.strategy.settings`: the values: settings, candidates, status, errors,
  optimizer names (no pycma);
- :mod:`~legbots_core.strategy.base`: :class:`SearchStrategy`, the interface the
  coordinator drives, and the generation loop and data checkpoints of the other optimizers;
- :mod:`~legbots_core.strategy.registry`: optimizer name -> strategy; the one restore;
- :mod:`~legbots_core.strategy.optuna_samplers`: TPE, Optuna's CMA-ES, NSGA-II (Optuna's
  one home);
- :mod:`~legbots_core.strategy.random_search`: the uniform random baseline;
- :mod:`~legbots_core.strategy.bipop`: the BIPOP restart schedule, pure functions (no pycma);
- :mod:`~legbots_core.strategy.cmaes`: :class:`Strategy`, which drives pycma, and its
  checkpoints;
- :mod:`~legbots_core.strategy.reference`: pycma's own BIPOP and test functions, what the
  strategy is compared with (tests and benchmarks only).

The names below are those ``legbots_core.strategy`` had when it was one module. They are
loaded on first use, so that the settings and the schedule (what an experiment is bound
to, and what ``legbots validate`` checks) load without pycma.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from legbots_core._lazy import lazy_exports

if TYPE_CHECKING:
    from legbots_core.strategy.cmaes import CHECKPOINT_MAGIC as CHECKPOINT_MAGIC
    from legbots_core.strategy.cmaes import CHECKPOINT_VERSION as CHECKPOINT_VERSION
    from legbots_core.strategy.cmaes import FLAT_PATIENCE as FLAT_PATIENCE
    from legbots_core.strategy.cmaes import FLAT_QUANTILE as FLAT_QUANTILE
    from legbots_core.strategy.cmaes import FLAT_STOPS as FLAT_STOPS
    from legbots_core.strategy.cmaes import FLAT_WIDE_STD as FLAT_WIDE_STD
    from legbots_core.strategy.cmaes import MEAN_INDEX as MEAN_INDEX
    from legbots_core.strategy.cmaes import X0_INDEX as X0_INDEX
    from legbots_core.strategy.cmaes import Randn as Randn
    from legbots_core.strategy.cmaes import Strategy as Strategy
    from legbots_core.strategy.cmaes import candidate_id as candidate_id
    from legbots_core.strategy.cmaes import flat_sigma_factor as flat_sigma_factor
    from legbots_core.strategy.cmaes import is_flat as is_flat
    from legbots_core.strategy.settings import Candidate as Candidate
    from legbots_core.strategy.settings import StrategyError as StrategyError
    from legbots_core.strategy.settings import StrategySettings as StrategySettings
    from legbots_core.strategy.settings import StrategyStatus as StrategyStatus
    from legbots_core.strategy.settings import TellError as TellError

__all__ = ["Candidate", "Strategy", "StrategyError", "StrategySettings", "StrategyStatus",
           "TellError"]

_HOME = {name: "settings" for name in ("Candidate", "StrategyError", "StrategySettings",
                                        "StrategyStatus", "TellError")} \
    | {name: "cmaes" for name in ("CHECKPOINT_MAGIC", "CHECKPOINT_VERSION", "FLAT_PATIENCE",
                                  "FLAT_QUANTILE", "FLAT_STOPS", "FLAT_WIDE_STD",
                                  "MEAN_INDEX", "X0_INDEX", "Randn", "Strategy",
                                  "candidate_id", "flat_sigma_factor", "is_flat")}


__getattr__, __dir__ = lazy_exports(__name__, _HOME, globals())
