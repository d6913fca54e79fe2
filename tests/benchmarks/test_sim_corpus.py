"""The corpus simulation benchmark's summary (tests/benchmarks/bench_sim_corpus.py) on
hand-made rows whose medians and misses are known."""

from __future__ import annotations

from typing import Any

import pytest

from tests.benchmarks.bench_sim import BUDGET_S, MAX_REPEAT, REPEAT, repeats
from tests.benchmarks.bench_sim_corpus import summary


def row(rid: str, backlash: bool, ratio: float, loop: str = "c",
        same: bool = True) -> dict[str, Any]:
    target = 1.05 if backlash else 1.10
    return {"robot": rid, "backlash": backlash, "loop": loop, "same_motion": same,
            "ratio": ratio, "ratio_cpu": ratio + 0.01, "ratio_median_pair": ratio - 0.01,
            "target": target, "meets": ratio <= target}


def test_medians_spread_and_misses_per_backlash_setting() -> None:
    rows = [row("r01", False, 1.02), row("r02", False, 1.12), row("r03", False, 1.06),
            row("r01", True, 1.00), row("r02", True, 1.07, loop="python"),
            row("r03", True, 1.04, same=False), row("r04", True, 1.03)]
    s = summary(rows)
    off, on = s["off"], s["on"]
    assert off["rows"] == 3 and on["rows"] == 4
    assert off["ratio"] == pytest.approx({"median": 1.06, "min": 1.02, "max": 1.12})
    assert off["ratio_cpu"]["median"] == pytest.approx(1.07)
    assert off["ratio_median_pair"]["median"] == pytest.approx(1.05)
    assert on["ratio"]["median"] == pytest.approx(1.035)  # even count: the middle two's mean
    assert off["over_target"] == ["r02"] and on["over_target"] == ["r02"]
    assert off["all_c_loop"] and off["all_same_motion"]
    assert not on["all_c_loop"] and not on["all_same_motion"]


def test_a_setting_without_rows_is_left_out() -> None:
    s = summary([row("r01", True, 1.0)])
    assert set(s) == {"on"} and s["on"]["over_target"] == []


def test_a_short_walk_gets_more_runs_within_the_bounds() -> None:
    assert repeats(BUDGET_S / 7) == min(MAX_REPEAT, max(REPEAT, 7))
    assert repeats(BUDGET_S / 7.5) == min(MAX_REPEAT, max(REPEAT, 8))  # rounded up
    assert repeats(BUDGET_S) == REPEAT  # a long walk still gets REPEAT
    assert repeats(BUDGET_S, least=3) == 3  # the corpus rows' own least
    assert repeats(BUDGET_S / 4, least=3) == 4
    assert repeats(1e-9) == MAX_REPEAT
