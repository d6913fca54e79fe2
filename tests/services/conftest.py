"""Fixtures for the service tests: one real local Ray (2 CPUs) for the whole session."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from services import actors
from tests.store.conftest import s3_endpoint  # noqa: F401  (the moto S3 server fixture)

TINY = """
[experiment]
name = "tiny"
seed = 5

[robot]
id = "r01"
[robot.fixed]
BODY = 20
L1 = 45
L2 = 65
L3 = 75

[task]
name = "walk"
duration_s = 0.3

[gait]
search = ["z", "freq", "dx", "lH"]

[simulation]
backlash = false

[optimizer]
restarts = 0
popsize = 4

[budget]
max_evaluations = 15

[workers]
count = 2

[streaming]
enabled = false
"""
"""Four gait parameters on a fixed r01, 0.3 s episodes: three generations of five."""


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[actors.Runtime]:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    rt = actors.connect(num_cpus=2, dashboard=False)
    yield rt
    actors.shutdown(rt)
