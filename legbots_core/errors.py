"""Errors raised by the core.

Every error a user can cause derives from :class:`LegbotsError`, so edges (the
CLI) can turn it into a clear message and exit status 2 without a traceback.
"""

from __future__ import annotations


class LegbotsError(Exception):
    """Base class of every error caused by user input or data."""


class GeometryError(LegbotsError):
    """A CSG tree cannot be evaluated (empty, non-manifold, invalid size)."""


class ComponentError(LegbotsError):
    """A component was asked for with bad parameters or produced bad geometry.

    Attributes:
        component: name of the component.
        parameter: name of the offending parameter, or None.
    """

    def __init__(self, component: str, message: str, parameter: str | None = None) -> None:
        where = f"component '{component}'"
        if parameter is not None:
            where += f", parameter '{parameter}'"
        super().__init__(f"{where}: {message}")
        self.component = component
        self.parameter = parameter
        self.reason = message
