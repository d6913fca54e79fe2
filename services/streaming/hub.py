"""The run's side: the hub session, the run's liveliness token, its progress.

The coordinator's process (``legbots submit``, ``legbots replay``, ``legbots live``) opens
the hub the workers and viewers connect to, and publishes ``legbots/runs/<run>/progress``.
"""

from __future__ import annotations

import json
import logging
import math
from typing import Any

import zenoh

from legbots_core.scores import OK_SCORE_BOUND
from services.live_codecs import StreamError, chunk, progress_key, run_token
from services.quantities import headline
from services.streaming.sessions import SessionOwner, endpoint, open_hub

log = logging.getLogger("legbots.streaming")


def progress_dict(p: Any) -> dict[str, Any]:
    """JSON-native progress from a ``services.coordinator.Progress``."""
    d = {k: v for k, v in vars(p).items() if not k.startswith("_")}
    d["best_score"] = d["best_score"] if math.isfinite(d["best_score"]) else None
    d["evals_per_s"] = p.evals_per_s
    return d


class RunStream(SessionOwner):
    """The coordinator's side: the hub session, the run's liveliness token, progress.

    Args:
        run: the run id.
        ep: the endpoint to listen on (or to connect to, when a hub is already there).
    """

    def __init__(self, run: str, ep: str) -> None:
        self.run, self.endpoint = chunk(run), ep
        self.session, self.role = open_hub(ep)
        try:
            self._token = self.session.liveliness().declare_token(run_token(run))
            self._pub = self.session.declare_publisher(
                progress_key(run), encoding=zenoh.Encoding.APPLICATION_JSON)
        except BaseException:
            self.session.close()
            raise
        self.history: list[tuple[int, float, float | None]] = []

    def progress(self, p: Any) -> None:
        """Publish the progress ``p`` (with the best's history, for late joiners: each
        entry [evaluations, best score, the best's distance mm or waypoints reached],
        the last None while the best is not ok)."""
        d = progress_dict(p)
        if d["best_score"] is not None and (not self.history
                                            or self.history[-1][1] != d["best_score"]):
            ok = d["best_score"] < OK_SCORE_BOUND
            value = headline(d.get("best_terms") or {})[2] if ok else None
            self.history.append((int(d["evaluations"]), float(d["best_score"]), value))
        d["history"] = self.history[-500:]
        try:
            self._pub.put(json.dumps(d, default=float))
        except Exception as e:  # the run goes on
            log.warning("progress not published: %s", e)



def open_run_stream(enabled: bool, run: str, configured: str | None,
                    override: str | None = None) -> RunStream | None:
    """The run's stream for ``legbots submit``, or None (disabled, or the endpoint is unusable).

    Args:
        enabled: the experiment's ``[streaming] enabled``.
        run: the run id.
        configured: the experiment's ``[streaming] endpoint``.
        override: the command line's endpoint (wins over the environment and the file).
    """
    if not enabled and override is None:
        return None
    ep = override or endpoint(configured)
    try:
        return RunStream(run, ep)
    except StreamError as e:
        log.warning("live streaming off: %s", e)
        return None
