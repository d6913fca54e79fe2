"""The ledger the golden files in ``tests/store/data/ledger-v1/`` hold, and how to write it.

The files were written by the ledger before its split by backend (``python -m
tests.store.ledger_golden`` regenerates them: run it only to add a layout, never to make
a changed writer pass). ``local/`` is a local root's run directory, ``objects/`` an object
store's.
"""

from __future__ import annotations

import sys
from pathlib import Path

from store.ledger import LedgerRoot, LedgerWriter

DATA = Path(__file__).parent / "data" / "ledger-v1"
RUN = "golden"
ROBOT = "cd" * 32
STATES = (b"\x00strategy state 1", b"\x00strategy state 2" * 3)


def write(root: LedgerRoot, run_id: str = RUN) -> None:
    """Three evaluations, a checkpoint, an evaluation and a generation, a second
    checkpoint (the first blob goes), one more evaluation (a lone record object)."""
    with LedgerWriter(root, run_id) as w:
        for i in range(3):
            w.evaluation(candidate_id=f"g0-c{i}", generation=0, params={"L1": 40.0 + i},
                         scores={"distance_m": 0.1 * i}, status="ok",
                         timings_s={"sim_s": 0.5}, robot_address=ROBOT, seed=7 + i,
                         code_version="0.1.0")
        w.checkpoint("strategy", STATES[0])
        w.evaluation(candidate_id="g1-c0", generation=1, params={"L1": 45.0},
                     scores={"distance_m": float("nan")}, status="failed", timings_s={},
                     robot_address=None, seed=11, code_version="0.1.0")
        w.generation(1, {"best": 0.2, "sigma": 0.3})
        w.checkpoint("strategy", STATES[1])
        w.append("note", {"text": "the last record stays one object"})


def tree(base: Path) -> dict[str, bytes]:
    """Every file under ``base`` by its ``/``-separated relative path."""
    return {p.relative_to(base).as_posix(): p.read_bytes()
            for p in sorted(base.rglob("*")) if p.is_file()}


if __name__ == "__main__":  # regenerate (see the module docstring)
    import shutil
    import tempfile

    from store.roots import FsspecRoot

    with tempfile.TemporaryDirectory() as tmp:
        write(Path(tmp))
        shutil.rmtree(DATA, ignore_errors=True)
        (DATA / "local").mkdir(parents=True)
        for rel, data in tree(Path(tmp) / "runs" / RUN).items():
            if rel != "lock":
                (DATA / "local" / rel).parent.mkdir(parents=True, exist_ok=True)
                (DATA / "local" / rel).write_bytes(data)
    mem = FsspecRoot(f"memory://ledger-golden-{id(DATA)}")
    write(mem)
    for path in mem.fs.find(f"{mem.base}/runs/{RUN}"):
        rel = str(path)[len(f"{mem.base}/runs/{RUN}/"):]
        (DATA / "objects" / rel).parent.mkdir(parents=True, exist_ok=True)
        (DATA / "objects" / rel).write_bytes(mem.fs.cat_file(path))
    print(sorted(tree(DATA)), file=sys.stderr)
