"""The first generation compiled while Ray starts (services.campaign.warmup): it asks what
the coordinator will ask, and leaves in the store exactly what a worker would have
compiled, so that the worker reads it instead of compiling."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from legbots_core.experiment.campaign import parse_runs
from legbots_core.strategy import registry as strategies
from services.campaign.prepare import Options, Prepared, SilentReporter, prepare
from services.campaign.warmup import Warmup, first_requests
from services.coordinator import Coordinator
from services.evaluation import WorkerContext
from store.artifacts import open_store
from tests.support import artifact_digest

EXPERIMENT = """
[experiment]
name = "warm"
seed = 3
[robot]
id = "r01"
[robot.fixed]
L1 = 45
L2 = 65
[task]
name = "walk"
duration_s = 0.2
[optimizer]
popsize = 4
[budget]
max_evaluations = 8
"""


def prepared(store: Path, text: str = EXPERIMENT) -> Prepared:
    (run,) = parse_runs(text, "warm.toml")
    pr = prepare(run, Options(store=str(store), dashboard=False), SilentReporter())
    assert isinstance(pr, Prepared)
    return pr


def robot_bytes(store: Path, requests: list) -> dict[str, str]:
    """Robot record address -> digest of the record and of every part it references."""
    st, ctx = open_store(str(store)), WorkerContext(str(store))
    out = {}
    for req in requests:
        _, address, _ = ctx.robot(req.robot, req.robot_values)
        art = st.get(address)
        assert art is not None
        out[address] = "|".join([artifact_digest(st, address)]
                                + [artifact_digest(st, r) for r in sorted(art.refs)])
    return out


def test_the_warm_up_asks_the_coordinators_first_generation_back_to_front(tmp_path):
    pr = prepared(tmp_path / "store")
    asked = strategies.new_strategy(pr.settings).ask()
    reqs = first_requests([pr])
    assert [r.candidate_id for r in reqs] == [c.id for c in reversed(asked)]
    coord = Coordinator(pr.run_id, pr.problem, pr.settings, pool=None,  # type: ignore[arg-type]
                        ledger_root=pr.root)
    coord.open()
    try:
        todo = coord.next_batch()
    finally:
        coord.close(ended=False)
    assert todo is not None
    assert {r.candidate_id: r.robot_values for r in reqs} == \
        {r.candidate_id: r.robot_values for r in todo}


def test_one_request_per_distinct_robot_and_none_for_a_resumed_run(tmp_path):
    fixed = EXPERIMENT.replace("L2 = 65", "L2 = 65\nBODY = 20\nL3 = 75")
    pr = prepared(tmp_path / "store", fixed)
    assert len(strategies.new_strategy(pr.settings).ask()) > 1
    assert len(first_requests([pr])) == 1  # the morphology is fixed: one robot
    assert first_requests([replace(pr, resumed=True)]) == []
    w = Warmup([replace(pr, resumed=True)]).start()
    assert w.stop().asked == 0


def test_a_warmed_store_holds_byte_for_byte_what_workers_compile(tmp_path):
    pr = prepared(tmp_path / "warm")
    stats = Warmup([pr]).run()
    reqs = first_requests([pr])
    assert stats.asked == len(reqs) > 1 and stats.compiled == stats.asked
    worker = WorkerContext(str(tmp_path / "warm"))
    for req in reqs:
        worker.robot(req.robot, req.robot_values)
    st = worker.cache.stats()
    assert st.misses == 0 and st.hits == len(reqs)  # every robot was read, none compiled
    assert robot_bytes(tmp_path / "warm", reqs) == robot_bytes(tmp_path / "cold", reqs)


def test_stop_ends_the_warm_up_early_and_says_what_it_did(tmp_path):
    pr = prepared(tmp_path / "store")
    w = Warmup([pr]).start()
    stats = w.stop()
    assert stats.compiled <= stats.asked
    assert not w.running
