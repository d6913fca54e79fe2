"""A strategy checkpoint written by an earlier legbots restores and resumes exactly.

``data/strategy_checkpoint_v2.bin`` was written by the code of main at a96459f (checkpoint
version 2, before the strategy modules became the ``legbots_core.strategy`` package), so
its pickle names the classes by their module paths of then (``legbots_core.strategy``,
``legbots_core.strategy_bipop``, ``legbots_core.strategy_settings``). Run ledgers hold
such blobs: moving a pickled class must keep them readable. The recipe: sphere
Σ(x − 0.3)², one finished run, one generation told of the next, one asked and not told,
then the checkpoint; ``.json`` holds what that code saw then, and the rest of the run the
restored strategy goes on to ask (its ids and points, and its final best f). The resumption
is checked in child processes under the writer's hash seed and two others: pycma keys its
solution archives by Python's salted hash of bytes, and a restore that did not key them
again drifted from the live run under another seed. The three children must agree bit for
bit (one machine, one BLAS); against the stored continuation the ids must be the same and
the points equal to 1e-9 relative, not to the bit: pycma's eigendecomposition runs in
numpy's LAPACK, whose last bits depend on the kernels OpenBLAS picks for the CPU (this AMD
EPYC and the machine that wrote the first digest differ at 1e-14 relative in the
final best f). Rewrite both only with a new ``CHECKPOINT_VERSION``, whose older blobs are
refused anyway.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from legbots_core.strategy.cmaes import Strategy, StrategySettings

DATA = Path(__file__).parent / "data"
BLOB = DATA / "strategy_checkpoint_v2.bin"
SEEN = json.loads((DATA / "strategy_checkpoint_v2.json").read_text())
ROOT = Path(__file__).resolve().parents[2]

RESUME = """
import json, sys
from pathlib import Path
import numpy as np
from legbots_core.strategy import Strategy
s = Strategy.restore(Path(sys.argv[1]).read_bytes())
trace = []
while not s.finished:
    cands = s.ask()
    s.tell({c.id: float(np.sum((np.asarray(c.x) - 0.3) ** 2)) for c in cands})
    trace += [[c.id, list(c.x)] for c in cands]
print(json.dumps({"trace": trace, "best_f": s.status.best_f}))
"""


def test_an_earlier_checkpoint_restores_where_it_stood() -> None:
    s = Strategy.restore(BLOB.read_bytes(), expected=StrategySettings(**SEEN["settings"]))
    assert len(s.runs) == SEEN["runs"]
    assert s.status.best_f == SEEN["best_f"]
    assert [[c.id, list(c.x)] for c in s.ask()] == SEEN["pending"]  # the pending generation
    assert not {"legbots_core.strategy_bipop", "legbots_core.strategy_settings"} & set(sys.modules)


def _resume(hash_seed: str) -> dict[str, Any]:
    r = subprocess.run([sys.executable, "-c", RESUME, str(BLOB)], capture_output=True,
                       text=True, timeout=120, cwd=ROOT,
                       env={**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    out: dict[str, Any] = json.loads(r.stdout)
    return out


def test_an_earlier_checkpoint_resumes_as_the_live_strategy_went_on() -> None:
    first, *others = [_resume(seed) for seed in ("0", "1", "4242")]
    assert all(o == first for o in others)  # the hash seed changes nothing
    trace, seen = first["trace"], SEEN["continuation"]
    assert [c[0] for c in trace] == [c[0] for c in seen]
    np.testing.assert_allclose(np.array([c[1] for c in trace]), np.array([c[1] for c in seen]),
                               rtol=1e-9, atol=1e-12)
    assert first["best_f"] == pytest.approx(SEEN["final_best_f"], rel=1e-9)
