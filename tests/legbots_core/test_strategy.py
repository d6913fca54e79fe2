"""The BIPOP CMA-ES strategy: identity, tell contract, exact checkpoints, schedule, quality."""

from __future__ import annotations

import itertools
import json
import math
import re
import statistics
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import ArrayLike

from legbots_core.errors import LegbotsError
from legbots_core.strategy.bipop import small_popsize, small_sigma
from legbots_core.strategy.cmaes import (
    MEAN_INDEX,
    Strategy,
    StrategyError,
    StrategySettings,
    TellError,
    flat_sigma_factor,
    is_flat,
)
from legbots_core.strategy.reference import (
    PLATEAU_EDGE,
    PLATEAU_VALUE,
    plateau01,
    pycma_default_popsize,
    rastrigin01,
    rosenbrock01,
    run_ours,
    run_pycma,
)

ID = re.compile(r"^r(\d{3})\.(default|large|small)\.g(\d{4})\.(x0|mean|c\d{3})$")


def sphere(x: tuple[float, ...]) -> float:
    return float(np.sum((np.asarray(x) - 0.3) ** 2))


def settings(**kw: object) -> StrategySettings:
    base: dict[str, object] = {"dimension": 4, "sigma0": 0.25, "seed": 5, "restarts": 3,
                               "max_evaluations": 1500}
    base.update(kw)
    return StrategySettings(**base)  # type: ignore[arg-type]


Trace = list[tuple[str, tuple[float, ...]]]
Objective = Callable[[tuple[float, ...]], float]


def step(s: Strategy, f: Objective = rastrigin01) -> Trace:
    """Ask a generation, tell f of it; the (id, x) of its candidates."""
    cands = s.ask()
    s.tell({c.id: f(c.x) for c in cands})
    return [(c.id, c.x) for c in cands]


def run_to_end(s: Strategy, f: Objective = rastrigin01) -> Trace:
    """Step until finished; the (id, x) of every candidate asked."""
    trace: Trace = []
    while not s.finished:
        trace.extend(step(s, f))
    return trace


# ----------------------------------------------------------------- settings


@pytest.mark.parametrize("kw", [{"seed": 0}, {"seed": -3}, {"dimension": 0},
                                {"x0": (0.5, 0.5)}, {"x0": (0.5, 0.5, 0.5, 1.5)},
                                {"sigma0": 0.0}, {"sigma0": math.nan}, {"restarts": -1},
                                {"popsize": 1}, {"max_evaluations": 5}, {"tolfun": -1.0}])
def test_bad_settings_raise_a_user_error(kw: dict[str, object]) -> None:
    with pytest.raises(StrategyError) as err:
        settings(**kw)
    assert isinstance(err.value, LegbotsError)


def test_defaults_are_the_papers() -> None:
    s = StrategySettings(dimension=8)
    assert (s.restarts, s.bipop, s.elitism, s.tolfun, s.tolx) == (3, True, True, 1e-6, 1e-3)
    assert s.resolved_sigma0 == 1 / 8
    assert s.seed >= 1


@pytest.mark.parametrize("d", [1, 2, 6, 10, 18, 40])
def test_default_popsize_is_pycmas(d: int) -> None:
    assert StrategySettings(dimension=d).resolved_popsize == pycma_default_popsize(d)


# ----------------------------------------------------------- candidates, ids


def test_candidates_stay_inside_the_box_even_from_a_corner() -> None:
    s = Strategy(settings(x0=(0.0, 1.0, 0.0, 1.0), sigma0=0.8, max_evaluations=600))
    for _, x in run_to_end(s, sphere):
        assert all(0.0 <= v <= 1.0 for v in x)


def test_same_settings_give_the_same_ids_and_vectors() -> None:
    a, b = Strategy(settings()), Strategy(settings())
    assert run_to_end(a) == run_to_end(b)


def test_another_seed_gives_other_vectors_but_the_same_ids() -> None:
    a, b = Strategy(settings()), Strategy(settings(seed=6))
    ta, tb = step(a), step(b)
    assert [i for i, _ in ta] == [i for i, _ in tb]
    assert [x for _, x in ta[1:]] != [x for _, x in tb[1:]]


def test_ids_name_run_regime_generation_and_index() -> None:
    s = Strategy(settings())
    seen: set[str] = set()
    while not s.finished:
        cands = s.ask()
        for c in cands:
            m = ID.match(c.id)
            assert m is not None, c.id
            assert (int(m.group(1)), m.group(2), int(m.group(3))) == (c.run, c.regime,
                                                                      c.generation)
            assert m.group(4) == {-1: "x0", -2: "mean"}.get(c.index, f"c{c.index:03d}")
        assert seen.isdisjoint(c.id for c in cands)
        seen.update(c.id for c in cands)
        s.tell({c.id: rastrigin01(c.x) for c in cands})


def test_every_run_starts_with_its_x0_when_elitist() -> None:
    x0 = (0.1, 0.2, 0.3, 0.4)
    s = Strategy(settings(x0=x0))
    firsts = []
    while not s.finished:
        cands = s.ask()
        if cands[0].generation == 0:
            firsts.append(cands[0])
        assert sum(c.index == -1 for c in cands) == (1 if cands[0].generation == 0 else 0)
        s.tell({c.id: rastrigin01(c.x) for c in cands})
    assert len(firsts) == len(s.runs) > 1
    assert all(c.index == -1 and np.allclose(c.x, x0, atol=1e-12) for c in firsts)


def test_no_x0_candidate_without_elitism() -> None:
    s = Strategy(settings(elitism=False))
    assert all(c.index >= 0 for c in s.ask())


def test_x0_at_the_optimum_stays_the_best() -> None:
    s = Strategy(settings(x0=(0.3, 0.3, 0.3, 0.3), max_evaluations=400))
    run_to_end(s, sphere)
    assert s.status.best_f == 0.0 and s.status.best_x == (0.3, 0.3, 0.3, 0.3)


def test_the_global_numpy_rng_does_not_change_the_run() -> None:
    clean = run_to_end(Strategy(settings()))
    s, noisy = Strategy(settings()), []
    while not s.finished:
        np.random.seed(123)  # noqa: NPY002 (what pycma does without a private randn)
        noisy.extend(step(s))
        np.random.rand(7)  # noqa: NPY002
    assert noisy == clean


def test_ask_while_pending_returns_the_same_generation() -> None:
    s = Strategy(settings())
    assert s.ask() == s.ask()
    assert s.status.pending


def test_ask_after_the_end_raises() -> None:
    s = Strategy(settings(max_evaluations=200))
    run_to_end(s)
    with pytest.raises(StrategyError, match="finished"):
        s.ask()
    last = s.runs[-1].plan
    with pytest.raises(TellError, match="already told"):
        s.tell({f"r{last.index:03d}.{last.regime}.g0000.c000": 1.0})


# ---------------------------------------------------------------------- tell


def test_tell_rejects_missing_unknown_repeated_and_non_finite_values() -> None:
    s = Strategy(settings())
    with pytest.raises(TellError, match="ask"):
        s.tell({})
    cands = s.ask()
    good = {c.id: rastrigin01(c.x) for c in cands}
    with pytest.raises(TellError, match="missing"):
        s.tell(dict(list(good.items())[:-1]))
    with pytest.raises(TellError, match="unknown"):
        s.tell({**good, "r000.default.g0009.c000": 1.0})
    with pytest.raises(TellError, match="unknown"):
        s.tell({**good, "bogus": 1.0})
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(TellError, match="penalty"):
            s.tell({**good, cands[1].id: bad})
    with pytest.raises(TellError, match="not a number"):
        s.tell({**good, cands[1].id: "1.0"})  # type: ignore[dict-item]
    s.tell(good)  # the failed tells left the generation pending and untouched
    with pytest.raises(TellError, match="already told"):
        s.tell(good)
    s.ask()
    with pytest.raises(TellError, match="already told"):
        s.tell(good)


def test_completion_order_does_not_matter() -> None:
    clean = run_to_end(Strategy(settings()))
    s, trace = Strategy(settings()), Trace()
    while not s.finished:
        cands = s.ask()
        s.tell({c.id: rastrigin01(c.x) for c in reversed(cands)})
        trace.extend((c.id, c.x) for c in cands)
    assert trace == clean


def test_failed_tells_do_not_change_the_run() -> None:
    clean = run_to_end(Strategy(settings()))
    s = Strategy(settings())
    cands = s.ask()
    with pytest.raises(TellError):
        s.tell({cands[0].id: 1.0})
    trace = [(c.id, c.x) for c in cands]
    s.tell({c.id: rastrigin01(c.x) for c in cands})
    trace.extend(run_to_end(s))
    assert trace == clean


def test_all_failed_generations_still_end_the_strategy() -> None:
    """σ grows on flat generations until the samples cover the box, then the run ends."""
    s = Strategy(settings(max_evaluations=None, restarts=2))
    run_to_end(s, lambda x: PLATEAU_VALUE)
    assert s.finished and len(s.runs) >= 3
    for r in s.runs:  # a small run's own budget may end it first
        assert r.stop == ("flat",) or (r.plan.regime == "small" and r.stop == ("budget",))
        assert 2 < r.flat_generations < 20


# ------------------------------------------------------------------ plateaus


def test_flatness_is_the_best_equal_to_the_70_percent_quantile() -> None:
    assert is_flat([5.0] * 12)
    assert is_flat([5.0] * 9 + [6.0, 7.0, 8.0])  # best = 9th best of 12 (⌈8.4⌉)
    assert not is_flat([5.0] * 8 + [6.0] * 4)
    assert not is_flat([1.0, 2.0, 3.0])
    assert flat_sigma_factor(0.25, 1.25) == pytest.approx(math.exp(0.4))


def test_a_flat_generation_grows_sigma_and_does_not_end_the_run() -> None:
    s = Strategy(settings(dimension=16, sigma0=1 / 16, max_evaluations=3000))
    sigmas = [s.status.sigma]
    for generation in range(1, 6):
        step(s, lambda x: PLATEAU_VALUE)
        st = s.status
        assert (st.run, st.generation, s.runs) == (0, generation, ())
        assert st.flat and st.sigma_boost > 1.4
        sigmas.append(st.sigma)
    assert all(b > a for a, b in itertools.pairwise(sigmas))
    assert sigmas[-1] > 4 * sigmas[0]


def test_a_generation_that_is_not_flat_is_not_boosted() -> None:
    s = Strategy(settings())
    step(s, sphere)
    assert not s.status.flat and s.status.sigma_boost == 1.0


def plateau_settings(**kw: object) -> StrategySettings:
    """d = 16, the paper's 3 restarts and σ0 = 1/d, x0 deep inside the plateau x_0 < 1/3."""
    x0 = (0.1, *(0.5,) * 15)
    assert plateau01(x0) == PLATEAU_VALUE and x0[0] + 3 / 16 < PLATEAU_EDGE
    base: dict[str, object] = {"dimension": 16, "x0": x0, "seed": 3, "restarts": 3,
                               "max_evaluations": 3000}
    base.update(kw)
    return StrategySettings(**base)  # type: ignore[arg-type]


def test_a_run_started_on_a_plateau_escapes_it_within_the_budget() -> None:
    s = Strategy(plateau_settings())
    run_to_end(s, plateau01)
    assert s.status.best_f < 1e-3 and s.status.evaluations <= 3000
    assert s.runs[0].best_f < 1e-3  # the first run left the plateau and converged ...
    assert s.runs[0].flat_generations >= 1  # ... though it started there


def test_restore_is_exact_across_flat_generations() -> None:
    ref = Strategy(plateau_settings(max_evaluations=600))
    full = run_to_end(ref, plateau01)
    assert ref.runs[0].flat_generations >= 1
    s, trace = Strategy(plateau_settings(max_evaluations=600)), []
    while not s.finished:
        s = Strategy.restore(s.checkpoint())
        asked = s.ask()
        s = Strategy.restore(s.checkpoint())  # between ask and tell, too
        assert s.ask() == asked
        trace.extend(step(s, plateau01))
    assert trace == full and s.status == ref.status and s.runs == ref.runs


# ---------------------------------------------------------------- final mean


def test_every_run_ends_with_its_mean_within_the_budget() -> None:
    s = Strategy(settings(max_evaluations=1500))
    means: list[tuple[int, tuple[float, ...]]] = []
    while not s.finished:
        run, es = s.status.run, s._es  # the pycma ES whose mean closes the run
        cands = s.ask()
        if any(c.index == MEAN_INDEX for c in cands):
            assert cands[0].index == MEAN_INDEX and cands[0].id.endswith(".mean")
            assert np.allclose(cands[0].x, es.result.xfavorite, atol=1e-12)
            assert len(cands) < s.status.popsize + 1
            means.append((run, cands[0].x))
        s.tell({c.id: rastrigin01(c.x) for c in cands})
        if means and means[-1][0] == run:
            assert s.status.run != run or s.finished  # the mean closes its run
    assert [r for r, _ in means] == list(range(len(s.runs)))
    assert s.status.evaluations == 1500  # the last run, stopped by the budget, used it all


# -------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("cut", [0, 1, 7, 25])
@pytest.mark.parametrize("between_ask_and_tell", [False, True])
def test_restored_strategy_continues_exactly(cut: int, between_ask_and_tell: bool) -> None:
    ref = Strategy(settings())
    full = run_to_end(ref)
    s, trace = Strategy(settings()), []
    for _ in range(cut):
        trace.extend(step(s))
    if between_ask_and_tell:
        asked = s.ask()
        s = Strategy.restore(s.checkpoint())
        assert s.ask() == asked
    else:
        s = Strategy.restore(s.checkpoint())
    trace.extend(run_to_end(s))
    assert trace == full
    assert s.status == ref.status and s.runs == ref.runs


def test_checkpoints_restore_exactly_at_every_generation() -> None:
    ref = Strategy(settings(max_evaluations=700))
    full = run_to_end(ref)
    s, trace = Strategy(settings(max_evaluations=700)), []
    while not s.finished:
        s = Strategy.restore(s.checkpoint())
        trace.extend(step(s))
    assert trace == full and s.status == ref.status


def test_a_checkpoint_resumes_exactly_in_another_process(tmp_path: Path) -> None:
    """What a killed and restarted coordinator does: restore from a file in a new process."""
    ref = Strategy(settings())
    full = run_to_end(ref)
    s, trace = Strategy(settings()), []
    for _ in range(5):
        trace.extend(step(s))
    s.ask()
    (tmp_path / "ckpt").write_bytes(s.checkpoint())
    code = textwrap.dedent(f"""
        import json, sys
        from pathlib import Path
        from legbots_core.strategy.cmaes import Strategy
        from legbots_core.strategy.reference import rastrigin01
        s = Strategy.restore(Path({str(tmp_path / "ckpt")!r}).read_bytes())
        trace = []
        while not s.finished:
            cands = s.ask()
            s.tell({{c.id: rastrigin01(c.x) for c in cands}})
            trace.extend([c.id, list(c.x)] for c in cands)
        json.dump({{"trace": trace, "best_f": s.status.best_f}}, sys.stdout)
    """)
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, check=True,
                         capture_output=True, text=True).stdout
    child = json.loads(out)
    trace.extend((i, tuple(x)) for i, x in child["trace"])
    assert trace == full and child["best_f"] == ref.status.best_f


def test_restore_refuses_other_settings() -> None:
    blob = Strategy(settings()).checkpoint()
    assert Strategy.restore(blob, expected=settings()).settings == settings()
    with pytest.raises(StrategyError, match="other strategy settings"):
        Strategy.restore(blob, expected=settings(seed=9))


def test_a_foreign_or_newer_blob_is_refused() -> None:
    blob = Strategy(settings()).checkpoint()
    with pytest.raises(StrategyError, match="not a legbots"):
        Strategy.restore(b"garbage" + blob)
    n = len(b"LEGBOTS-STRATEGY")
    with pytest.raises(StrategyError, match="version"):
        Strategy.restore(blob[:n] + (99).to_bytes(2, "big") + blob[n + 2:])


# ----------------------------------------------------------------- schedule


def test_small_population_formulas_at_their_ends() -> None:
    assert small_popsize(10, 80, 0.0) == 10
    assert small_popsize(10, 80, 0.999999) == 39  # ⌊10 · 4^(1−ε)⌋, below ½ λ_l = 40
    assert small_popsize(10, 80, 0.5) == math.floor(10 * 4**0.25)
    assert small_sigma(0.2, 0.0) == 0.2
    assert small_sigma(0.2, 0.5) == pytest.approx(0.02)


def check_schedule(s: Strategy) -> None:
    st = s.settings
    lam, sigma0 = st.resolved_popsize, st.resolved_sigma0
    runs = s.runs
    assert runs[0].plan.regime == "default" and runs[0].plan.popsize == lam
    assert runs[0].plan.sigma0 == sigma0
    small_total, large_total, last_large = runs[0].evaluations, 0, None
    for r in runs[1:]:
        p = r.plan
        if p.regime == "large":
            assert p.popsize == lam * 2**p.large_restart and p.sigma0 == sigma0
            previous = 0 if last_large is None else last_large.plan.large_restart
            assert p.large_restart == previous + 1
            large_total += r.evaluations
            last_large = r
        else:
            assert st.bipop and p.regime == "small" and last_large is not None
            assert small_total < large_total  # the regime with fewer evaluations goes next
            assert lam <= p.popsize <= last_large.plan.popsize // 2
            assert sigma0 / 100 < p.sigma0 <= sigma0
            assert p.budget is not None
            assert p.budget <= min(last_large.evaluations // 2, large_total - small_total)
            assert r.evaluations <= p.budget
            small_total += r.evaluations
            assert small_total <= large_total
    assert sum(r.evaluations for r in runs) == s.status.evaluations
    if st.max_evaluations is not None:
        assert s.status.evaluations <= st.max_evaluations
    assert sum(r.plan.regime == "large" for r in runs) <= st.restarts


def test_bipop_schedule_follows_hansen_2009() -> None:
    s = Strategy(settings(dimension=6, restarts=4, max_evaluations=None, sigma0=0.3))
    run_to_end(s)
    check_schedule(s)
    regimes = [r.plan.regime for r in s.runs]
    assert regimes.count("large") == 4 and regimes[-1] == "large"  # ends after restart 4
    assert regimes.count("small") >= 2
    assert len({r.plan.seed for r in s.runs}) == len(s.runs)


def test_bipop_schedule_under_a_budget() -> None:
    s = Strategy(settings(dimension=6, restarts=9, max_evaluations=8000, sigma0=0.3))
    run_to_end(s)
    check_schedule(s)
    n_large = sum(r.plan.regime == "large" for r in s.runs)
    assert n_large < 9  # the budget ended it, not the restarts
    next_large_cost = s.settings.resolved_popsize * 2 ** (n_large + 1) + 1
    assert 8000 - s.status.evaluations < next_large_cost


def test_ipop_without_bipop_only_doubles() -> None:
    s = Strategy(settings(bipop=False, restarts=2, max_evaluations=None))
    run_to_end(s)
    check_schedule(s)
    assert [r.plan.popsize for r in s.runs] == [8, 16, 32]


# ------------------------------------------------------------------- quality


SEEDS = (1, 2, 3, 4, 5, 6, 7)


@pytest.mark.parametrize(("f", "d", "budget", "factor", "eps"),
                         [(rastrigin01, 6, 3000, 1.5, 1.0), (rosenbrock01, 10, 3000, 1.5, 0.5)])
def test_comparable_to_pycmas_own_bipop(f: Callable[[ArrayLike], float], d: int, budget: int,
                                        factor: float, eps: float) -> None:
    """Median best over 7 seeds, same x0 (random, per seed), σ0 0.25, restarts 9, same budget.

    Measured (3000 evaluations; pycma's best within its first 3000, though fmin2 passes
    the budget by < 1 generation):
      6-D Rastrigin (optimum 0 at x ≈ 0.373): ours median 3.00
        [2.00 3.98 3.00 2.00 4.98 6.01 3.00], pycma fmin2 median 2.99
        [5.00 2.99 7.36 3.99 2.00 2.00 2.99].
      10-D Rosenbrock (optimum 0 at x = 0.75): ours median 1.52
        [0.77 4.58 1.76 0.79 1.21 2.92 1.52], pycma median 2.37
        [4.28 3.40 0.37 2.37 0.86 4.70 1.88].
    Asserted: our median ≤ 1.5 · pycma's median + 1.0 (Rastrigin) or + 0.5 (Rosenbrock);
    the seed-to-seed spread of either is larger than the difference of the medians.
    """
    ours, theirs = [], []
    for seed in SEEDS:
        x0 = tuple(float(v) for v in np.random.default_rng(100 + seed).random(d))
        ours.append(run_ours(f, StrategySettings(dimension=d, x0=x0, sigma0=0.25, seed=seed,
                                                 restarts=9, max_evaluations=budget)).best_f)
        theirs.append(run_pycma(f, x0, 0.25, seed=seed, restarts=9,
                                max_evaluations=budget).best_f)
    assert statistics.median(ours) <= factor * statistics.median(theirs) + eps, (ours, theirs)


def test_the_package_serves_the_one_modules_names_and_left_nothing_at_the_old_paths() -> None:
    import legbots_core.strategy as package
    from legbots_core.strategy import cmaes
    from legbots_core.strategy import settings as values
    for name in ("Candidate", "StrategyError", "StrategySettings", "StrategyStatus",
                 "TellError"):
        assert getattr(package, name) is getattr(values, name)
    for name in ("Strategy", "Randn", "MEAN_INDEX", "X0_INDEX", "is_flat", "candidate_id",
                 "CHECKPOINT_VERSION"):
        assert getattr(package, name) is getattr(cmaes, name)
    core = Path(package.__file__).parents[1]
    assert not [p.name for p in core.glob("strategy*.py")]


# ------------------------------------------------------- a larger budget (--continue)


@pytest.mark.parametrize("budget", [57, 60])  # ended at once (57) / after a closing generation
def test_a_run_ended_by_its_budget_goes_on_where_it_stopped_when_the_budget_grows(
        budget: int) -> None:
    s = Strategy(settings(restarts=0, max_evaluations=budget))
    before = run_to_end(s, sphere)
    assert s.finished and s.runs[-1].stop == ("budget",)
    blob = s.checkpoint()
    a = Strategy.restore(blob)
    a.extend_budget(150)
    assert not a.finished
    more = run_to_end(a, sphere)
    gens = [int(ID.match(i).group(3)) for i, _ in before]  # type: ignore[union-attr]
    new_gens = [int(ID.match(i).group(3)) for i, _ in more]  # type: ignore[union-attr]
    assert new_gens[0] == max(gens) + 1 and not {i for i, _ in more} & {i for i, _ in before}
    assert {ID.match(i).group(1) for i, _ in more} == {"000"}  # type: ignore[union-attr]
    assert budget < a.status.evaluations <= 150
    assert a.status.best_f <= s.status.best_f
    b = Strategy.restore(blob)  # deterministic: the same extension asks the same
    b.extend_budget(150)
    assert run_to_end(b, sphere) == more and b.status == a.status


def test_a_run_under_way_gets_the_added_evaluations() -> None:
    s = Strategy(settings(restarts=0, max_evaluations=60))
    step(s, sphere)
    s.extend_budget(150)
    run_to_end(s, sphere)
    assert 60 < s.status.evaluations <= 150


def test_a_finished_strategy_with_its_restarts_used_stays_finished() -> None:
    s = Strategy(settings(restarts=1, max_evaluations=100000, tolfun=1e-1, tolx=1e-1))
    run_to_end(s, sphere)
    assert s.finished and s.runs[-1].stop != ("budget",)
    s.extend_budget(200000)
    assert s.finished


def test_the_budget_only_grows() -> None:
    s = Strategy(settings(max_evaluations=60))
    with pytest.raises(LegbotsError, match="only grow"):
        s.extend_budget(60)
