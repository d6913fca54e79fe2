"""Shared fixtures for the whole suite.

``services`` is imported first, before any test module can import ray or numpy: it
fixes the environment Ray reads once at import (loopback only) and the one BLAS
thread, exactly as the CLI does (see services/__init__.py).
"""

import services  # noqa: F401  (for its environment, before ray is imported)
