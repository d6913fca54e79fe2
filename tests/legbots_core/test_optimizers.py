"""Every optimizer behind the one strategy interface: determinism from the seed, the budget,
exact resumes from a data checkpoint after any generation (in another process, under another
hash seed), and the objectives' Pareto front and hypervolume against brute force."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from legbots_core.objectives import (
    dominates,
    hypervolume_2d,
    minimized,
    objectives_of,
    pareto_front,
)
from legbots_core.scores import Status, penalty
from legbots_core.strategy.base import JSON_MAGIC, SearchStrategy
from legbots_core.strategy.reference import rastrigin01
from legbots_core.strategy.registry import FACTORIES, new_strategy, restore_strategy
from legbots_core.strategy.settings import (
    OPTIMIZERS,
    SINGLE_OBJECTIVE,
    StrategyError,
    StrategySettings,
    TellError,
)

OTHERS = [n for n in OPTIMIZERS if n != "bipop"]
MULTI = [n for n in OPTIMIZERS if n not in SINGLE_OBJECTIVE]
ROOT = Path(__file__).resolve().parents[2]


def settings(name: str, **kw: Any) -> StrategySettings:
    base: dict[str, Any] = {"dimension": 3, "x0": (0.5, 0.5, 0.5), "seed": 5, "popsize": 5,
                            "max_evaluations": 42, "name": name, "restarts": 2}
    return StrategySettings(**{**base, **kw})


def two(x: tuple[float, ...]) -> tuple[float, float]:
    """Two conflicting objectives: near 0.2 and near 0.8 in every coordinate."""
    return (sum((v - 0.2) ** 2 for v in x), sum((v - 0.8) ** 2 for v in x))


def step(s: SearchStrategy, k: int = 1) -> list[tuple[str, tuple[float, ...]]]:
    cands = s.ask()
    s.tell({c.id: two(c.x) if k == 2 else rastrigin01(c.x) for c in cands})
    return [(c.id, c.x) for c in cands]


def run(s: SearchStrategy, k: int = 1) -> list[tuple[str, tuple[float, ...]]]:
    trace = []
    while not s.finished:
        trace.extend(step(s, k))
    return trace


def test_every_name_has_a_strategy() -> None:
    assert tuple(FACTORIES) == OPTIMIZERS
    for name in OPTIMIZERS:
        assert new_strategy(settings(name)).settings.name == name


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_a_strategy_is_deterministic_from_its_seed(name: str) -> None:
    a, b = run(new_strategy(settings(name))), run(new_strategy(settings(name)))
    assert a == b
    other = run(new_strategy(settings(name, seed=6)))
    assert [i for i, _ in other][:5] == [i for i, _ in a][:5]  # ids from content, not values
    assert [x for _, x in other] != [x for _, x in a]


@pytest.mark.parametrize("name", OTHERS)
def test_a_strategy_spends_its_budget_exactly_starting_from_x0(name: str) -> None:
    s = new_strategy(settings(name))
    trace = run(s)
    assert len(trace) == 42 and s.status.evaluations == 42 and s.finished
    assert len({i for i, _ in trace}) == 42
    assert all(0.0 <= v <= 1.0 for _, x in trace for v in x)
    first = trace[0]
    if name == "optuna-cmaes":  # x0 is the mean it samples around
        assert first[0].endswith("c000")
    else:
        assert first == ("r000.default.g0000.x0", (0.5, 0.5, 0.5))
    with pytest.raises(StrategyError, match="finished"):
        s.ask()
    assert s.status.best_f == min(rastrigin01(x) for _, x in trace)


@pytest.mark.parametrize("name", OTHERS)
def test_tell_checks_ids_and_values(name: str) -> None:
    s = new_strategy(settings(name))
    with pytest.raises(TellError, match="call ask"):
        s.tell({})
    cands = s.ask()
    good = {c.id: 1.0 for c in cands}
    with pytest.raises(TellError, match="missing"):
        s.tell(dict(list(good.items())[1:]))
    with pytest.raises(TellError, match="unknown"):
        s.tell({**good, "r000.default.g0009.c000": 1.0})
    with pytest.raises(TellError, match="penalty"):
        s.tell({**good, cands[0].id: float("nan")})
    with pytest.raises(TellError, match="objective"):
        s.tell({**good, cands[0].id: (1.0, 2.0)})
    s.tell(good)
    with pytest.raises(TellError, match="already told"):
        s.tell(good)


@pytest.mark.parametrize("name", OPTIMIZERS)
def test_a_checkpoint_after_any_generation_resumes_exactly(name: str) -> None:
    full = run(new_strategy(settings(name)))
    s = new_strategy(settings(name))
    trace: list[tuple[str, tuple[float, ...]]] = []
    while not s.finished:
        restored = restore_strategy(s.checkpoint(), expected=settings(name))
        assert restored.status == s.status
        rest = trace + run(restored)
        assert rest == full
        trace.extend(step(s))


@pytest.mark.parametrize("name", OTHERS)
def test_a_checkpoint_is_data_not_a_pickle(name: str) -> None:
    s = new_strategy(settings(name))
    step(s)
    blob = s.checkpoint()
    assert blob.startswith(JSON_MAGIC)
    body = json.loads(blob[len(JSON_MAGIC):])
    assert body["name"] == name and len(body["generations"]) == 1


@pytest.mark.parametrize("name", OTHERS)
def test_a_tampered_or_foreign_checkpoint_is_refused(name: str) -> None:
    s = new_strategy(settings(name))
    step(s)
    step(s)
    body = json.loads(s.checkpoint()[len(JSON_MAGIC):])
    body["generations"][1]["digest"] = "0" * 64  # what another library version would ask
    with pytest.raises(StrategyError, match="generation 1 is asked otherwise"):
        restore_strategy(JSON_MAGIC + json.dumps(body).encode())
    with pytest.raises(StrategyError, match="other strategy settings"):
        restore_strategy(s.checkpoint(), expected=settings(name, seed=9))
    with pytest.raises(StrategyError, match="corrupt"):
        restore_strategy(JSON_MAGIC + b"{not json")


@pytest.mark.parametrize("name", MULTI)
def test_a_multi_objective_checkpoint_resumes_exactly_in_another_process_and_hash_seed(
        name: str, tmp_path: Path) -> None:
    """What a killed and restarted coordinator does, under another PYTHONHASHSEED."""
    kw: dict[str, Any] = {"objectives": 2, "max_evaluations": 40}
    full = run(new_strategy(settings(name, **kw)), 2)
    s = new_strategy(settings(name, **kw))
    trace = step(s, 2) + step(s, 2) + step(s, 2)
    (tmp_path / "ckpt").write_bytes(s.checkpoint())
    code = textwrap.dedent(f"""
        import json, sys
        from pathlib import Path
        from legbots_core.strategy.registry import restore_strategy
        s = restore_strategy(Path({str(tmp_path / "ckpt")!r}).read_bytes())
        trace = []
        while not s.finished:
            cands = s.ask()
            s.tell({{c.id: (sum((v - 0.2) ** 2 for v in c.x), sum((v - 0.8) ** 2 for v in c.x))
                    for c in cands}})
            trace.extend([c.id, list(c.x)] for c in cands)
        json.dump(trace, sys.stdout)
    """)
    for hash_seed in ("0", "12345"):
        out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True,
                             capture_output=True, text=True,
                             env={**os.environ, "PYTHONHASHSEED": hash_seed}).stdout
        child = [(i, tuple(x)) for i, x in json.loads(out)]
        assert trace + child == full


def test_nsga2_approaches_the_pareto_set_better_than_its_first_generation() -> None:
    """On two(x) the Pareto set is the diagonal x = (t, t, t), t in [0.2, 0.8], whose front
    (3(t − 0.2)², 3(0.8 − t)²) is known in closed form: after 200 evaluations NSGA-II's
    points dominate at least 98.5 % of its area (its first generation: 95.6 %)."""
    s = new_strategy(settings("nsga2", objectives=2, max_evaluations=200, popsize=10))
    first = [two(x) for _, x in step(s, 2)]
    rest = [two(x) for _, x in run(s, 2)]
    ref = (3.0, 3.0)
    t = np.linspace(0.2, 0.8, 20001)
    exact = hypervolume_2d(list(zip(3 * (t - 0.2) ** 2, 3 * (0.8 - t) ** 2, strict=True)), ref)
    assert hypervolume_2d(first + rest, ref) > hypervolume_2d(first, ref)
    assert hypervolume_2d(first + rest, ref) >= 0.985 * exact


# ---- objectives ------------------------------------------------------------------------


def test_walk_objectives_read_the_stored_terms_and_failures_are_dominated() -> None:
    objs = objectives_of("walk", ["distance", "energy"])
    ok = minimized(objs, Status.OK, 0.5, {"x_mm": 120.0, "energy_nms": 3.0})
    assert ok == (-120.0, 3.0)
    bad = minimized(objs, Status.UNSTABLE, penalty(Status.UNSTABLE, completed=0.5), {})
    assert dominates(ok, bad) and bad[0] == penalty(Status.UNSTABLE, completed=0.5)
    assert minimized(objs, Status.OK, 0.5, {"x_mm": 1.0}) == (-1.0, penalty(Status.FAILED))


def test_checkpoint_objectives_grade_finishers_above_everyone_else() -> None:
    speed, time = objectives_of("checkpoints", ["speed", "time"])
    done = {"reached": 4.0, "left": 0.0, "distance_mm": 0.0, "duration_s": 10.0,
            "energy_nms": 1.0}
    part = {"reached": 1.0, "left": 3.0, "distance_mm": 100.0, "duration_s": 15.0,
            "energy_nms": 1.0}
    course = 500 + 500 + 300 + float(np.hypot(800, 500))
    assert speed.natural(done) == pytest.approx(course / 10.0)
    assert speed.natural(part) == pytest.approx((500 + 400) / 15.0)
    assert time.natural(done) == 10.0 and time.natural(part) == pytest.approx(3e6 + 100)


def _front_brute(points: list[tuple[float, float]]) -> set[tuple[float, float]]:
    return {p for p in points if not any(q[0] <= p[0] and q[1] <= p[1] and q != p
                                         for q in points)}


def test_the_front_and_hypervolume_agree_with_brute_force() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        pts = [tuple(float(v) for v in p) for p in rng.integers(0, 8, size=(25, 2))]
        front = [pts[i] for i in pareto_front(pts)]
        assert set(front) == _front_brute(pts) and len(front) == len(set(front))
        # hypervolume: count the unit cells of the grid dominated by some point
        ref = (8.0, 8.0)
        cells = sum(any(p[0] <= cx and p[1] <= cy for p in pts)
                    for cx, cy in itertools.product(range(8), range(8)))
        assert hypervolume_2d(pts, ref) == cells


@pytest.mark.parametrize("name", OTHERS)
def test_a_continued_budget_goes_on_and_its_checkpoint_replays_the_smaller_budget(
        name: str) -> None:
    """32 evaluations end with a generation of 2 (5 + 5 ... + 2); raised to 45, the search
    goes on, and a restore replays the short generation as it was asked."""
    s = new_strategy(settings(name, max_evaluations=32))
    first = run(s)
    assert len(first) == 32 and s.finished
    s.extend_budget(45)
    assert not s.finished and s.settings.max_evaluations == 45
    blob = s.checkpoint()
    rest = run(s)
    assert len(rest) == 13 and s.finished
    restored = restore_strategy(blob, expected=settings(name, max_evaluations=45))
    assert run(restored) == rest
    with pytest.raises(StrategyError, match="only grow"):
        s.extend_budget(40)
