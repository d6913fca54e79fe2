"""Shared fixtures for the whole suite.

``services`` is imported first, before any test module can import ray or numpy: it
fixes the environment Ray reads once at import (loopback only) and the one BLAS
thread, exactly as the CLI does (see services/__init__.py). pyproject.toml's
``-p services`` loads it even earlier, before the plugins (zarr's imports numpy);
the import here keeps it first when pytest runs without that option.
"""

import services  # noqa: F401  (for its environment, before ray is imported)
