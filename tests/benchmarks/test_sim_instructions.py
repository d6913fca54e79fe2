"""The instruction-count benchmark's reading of callgrind dumps
(tests/benchmarks/bench_sim_instructions.py): a dump in callgrind's own format whose self
costs are known, and the comparison of two such counts."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.benchmarks.bench_sim_instructions import compare, functions

DUMP = """\
# callgrind format
version: 1
creator: callgrind-3.19.0
positions: line
events: Ir
summary: 1060
totals: 1060

fl=/src/loop.c
fn=Loop_run
10 100
11 20
cfl=/src/step.c
cfn=step_once
calls=6000 5
12 900
fn=step_once
5 900
fl=/usr/lib/libc.so.6
fn=__memcpy_avx_unaligned_erms
0 40
"""


def test_self_costs_skip_the_inclusive_cost_of_each_call(tmp_path: Path) -> None:
    dump = tmp_path / "cg.1"
    dump.write_text(DUMP)
    fns = functions(dump)
    assert sum(fns.values()) == 1060  # the dump's total
    assert fns == {"Loop_run": 120, "step_once": 900, "__memcpy_avx_unaligned_erms": 40}


def test_a_dump_whose_self_costs_miss_its_total_is_refused(tmp_path: Path) -> None:
    dump = tmp_path / "cg.1"
    dump.write_text(DUMP.replace("totals: 1060", "totals: 1100"))
    with pytest.raises(ValueError, match="1060, not 1100"):
        functions(dump)


def test_the_difference_is_split_by_function_and_copies_apart() -> None:
    evaluation = {"step": 1000, "servo": 30, "__memcpy_avx_unaligned_erms": 60, "parse": 0}
    bare = {"step": 1000, "parse": 10, "__memmove_avx_unaligned_erms": 5}
    r = compare(evaluation, bare)
    assert (r["evaluation"], r["bare"], r["difference"]) == (1090, 1015, 75)
    assert r["ratio"] == pytest.approx(1090 / 1015)
    assert r["memcpy"] == {"evaluation": 60, "bare": 5}
    assert r["ratio_without_memcpy"] == pytest.approx(1030 / 1010)
    assert [t["function"] for t in r["top"]] == ["__memcpy_avx_unaligned_erms", "servo"]
    assert r["top"][1]["share"] == pytest.approx(30 / 75)
    assert [(t["function"], t["extra"]) for t in r["fewer"]] == [
        ("parse", -10), ("__memmove_avx_unaligned_erms", -5)]
