"""Evaluations in physical units, and the plain progress lines of a run without a terminal."""

from __future__ import annotations

from services.coordinator import Progress
from services.progress import PlainProgress
from services.quantities import outcome, param_info, physical, why

WALK = {"x_mm": 2359.4, "y_mm": 12.0, "speed_mm_s": 393.2, "energy_nms": 3.2617,
        "impulse_ns": 0.2518, "duration_s": 6.0}


def test_a_walk_reads_in_mm_mm_per_s_n_m_s_and_n_s_with_the_score_beside() -> None:
    assert outcome("ok", WALK, 7.0652e-05) == (
        "ok: x 2359 mm, 393 mm/s, E 3.26 N·m·s, C 0.25 N·s (score 7.0652e-05)")


def test_checkpoints_read_as_waypoints_and_the_time_to_the_last() -> None:
    done = {"reached": 4.0, "duration_s": 9.84, "distance_mm": 0.0, "energy_nms": 12.1,
            "impulse_ns": 0.1}
    assert physical(done) == "4/4 waypoints, the last at 9.84 s, E 12.1 N·m·s, C 0.10 N·s"
    part = {**done, "reached": 2.0, "distance_mm": 231.0}
    assert physical(part).startswith("2/4 waypoints, 231 mm from the next")


def test_why_names_the_reason_of_every_status_that_is_not_ok() -> None:
    assert why("unstable", {"unstable_at_s": 0.5, "unstable_code": 3.0}) == (
        "contact forces exploded (max_contact_n) at 0.50 s; stopped")
    assert "2 link pairs interpenetrate 7.1 mm deep" in why(
        "infeasible", {"overlap_depth_mm": 7.06, "overlap_pairs": 2.0})
    assert why("failed", {}, "RobotFileError: r99") == "RobotFileError: r99"
    assert why("timeout", {}) == "the evaluation ran out of wall time"
    assert outcome("ok", WALK, 1e-4) != outcome("unstable", WALK, 3e9)


def test_every_gait_parameter_has_a_unit_and_a_meaning() -> None:
    names = ("x", "y", "z", "freq", "lX", "lH", "lS", "support", "dx", "p2", "p6", "maxTurn",
             "kt")
    for name in names:
        unit, doc = param_info(name, n_legs=6)
        assert unit and doc, name
    assert param_info("z") == ("mm", "posture: body height above the feet")
    assert param_info("freq")[0] == "Hz" and param_info("unknown") == ("", "")


def test_plain_progress_prints_one_line_per_generation_in_physical_units() -> None:
    lines: list[str] = []
    out = PlainProgress("tiny-abc", 15, lines.append)
    p = Progress(generation=0, evaluations=1, best_score=1e-3, best_terms=WALK)
    out.update(p)  # an evaluation within generation 0: no line yet
    assert lines == []
    p.generation, p.evaluations, p.popsize, p.sigma = 1, 5, 4, 0.25
    p.failures, p.not_ok = 1, {"infeasible": 1}
    out.update(p)
    out.update(p)  # the same generation again: nothing new
    assert len(lines) == 1
    assert lines[0].startswith("tiny-abc: generation 1 (run 0 default, λ 4, σ 0.25): 5/15 "
                               "evaluations, best x 2359 mm, 393 mm/s")
    assert "(score 0.001)" in lines[0] and "1 not ok (1 infeasible)" in lines[0]
    p.generation, p.best_score, p.best_terms = 2, 4.2e9, {"overlap_depth_mm": 6.0}
    out.update(p)
    assert "no ok evaluation yet (score 4.2e+09)" in lines[1]
