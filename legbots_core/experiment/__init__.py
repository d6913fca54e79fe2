"""Experiment files: parsed once into frozen, typed settings and bound to their robot.

Modules, in the order a file goes through them:

- :mod:`~legbots_core.experiment.reader`: the strict TOML reader (line numbers, unknown
  keys with "did you mean"), shared with robot and gait files;
- :mod:`~legbots_core.experiment.model`: the frozen :class:`Experiment` and its sections,
  its canonical JSON, digest and run id;
- :mod:`~legbots_core.experiment.parse`: an experiment file into an :class:`Experiment`;
- :mod:`~legbots_core.experiment.campaign`: a campaign file into its runs;
- :mod:`~legbots_core.experiment.binding`: an experiment bound to its robot (the search
  space and the strategy settings).

The names below are those ``legbots_core.experiment`` had when it was one module (and
:class:`Experiment`). They are loaded on first use: the gait and robot modules import the
light reader, and loading ``parse`` with the package would load the simulation and
pybullet with them, and run back into those very modules (``parse`` -> ``model`` ->
``sim`` -> ``gait``: a circular import).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from legbots_core._lazy import lazy_exports

if TYPE_CHECKING:
    from legbots_core.experiment.model import OVERLAP_KEY, Experiment
    from legbots_core.experiment.parse import (
        ENDPOINT_PATTERN,
        NAME_PATTERN,
        SECTIONS,
        gait_specs,
        key_part,
        load_experiment,
        parse_experiment,
        parse_mapping,
        read_text,
    )

__all__ = ["ENDPOINT_PATTERN", "NAME_PATTERN", "OVERLAP_KEY", "SECTIONS", "Experiment",
           "gait_specs", "key_part", "load_experiment", "parse_experiment", "parse_mapping",
           "read_text"]

_HOME = {name: "parse" for name in __all__} | {"Experiment": "model", "OVERLAP_KEY": "model"}


__getattr__, __dir__ = lazy_exports(__name__, _HOME, globals())
