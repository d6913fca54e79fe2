"""zenoh sessions for every role: the hub listens, workers and viewers are its clients.

Topology (docs/ecosystem.md §1): one hub listens (the ``legbots submit`` or ``legbots
replay`` process, on ``tcp/127.0.0.1:7447`` by default); workers and viewers connect to
it as ``mode: "client"`` (peer leaves of one hub cannot reach each other). Scouting is
off. The hub listens on loopback only unless ``LEGBOTS_ZENOH_OPEN=1`` is set.
"""

from __future__ import annotations

import json
import os
from typing import Self

import zenoh

from legbots_core.experiment.model import DEFAULT_ENDPOINT
from legbots_core.inputs import listen_refusal
from services.live_codecs import StreamError

Session = zenoh.Session
"""An open zenoh session (for annotations outside this package, which never import zenoh)."""

ENV_ENDPOINT = "LEGBOTS_ZENOH"
"""Environment variable overriding the endpoint of the experiment file."""


def endpoint(configured: str | None = None) -> str:
    """The endpoint: ``$LEGBOTS_ZENOH``, else ``configured``, else ``tcp/127.0.0.1:7447``."""
    return os.environ.get(ENV_ENDPOINT) or configured or DEFAULT_ENDPOINT


def _config(mode: str, listen: list[str], connect: list[str], lease_ms: int) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": mode, "listen": {"endpoints": listen}, "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}}}))


def hub_config(ep: str) -> zenoh.Config:
    """A peer that listens on ``ep`` and connects nowhere (the hub)."""
    return _config("peer", [ep], [], 10000)


def client_config(ep: str, lease_ms: int = 3000) -> zenoh.Config:
    """A client of the hub at ``ep`` (a short lease: a hung client disappears in seconds)."""
    return _config("client", [], [ep], lease_ms)


def open_client(ep: str) -> zenoh.Session:
    """A client session to the hub at ``ep``.

    Raises:
        StreamError: nobody listens there (zenoh fails at once in client mode).
    """
    try:
        return zenoh.open(client_config(ep))
    except zenoh.ZError as e:
        raise StreamError(f"no zenoh hub at {ep}: {e}") from None


def open_hub(ep: str) -> tuple[zenoh.Session, str]:
    """Listen on ``ep``; if another hub already does, become its client.

    Returns:
        (session, role) with role ``"hub"`` or ``"client"``.

    Raises:
        StreamError: neither works (a bad endpoint), or ``ep`` is not on loopback
            and ``LEGBOTS_ZENOH_OPEN=1`` is not set (secure by default).
    """
    refusal = listen_refusal(ep)  # the rule `legbots validate` applies to [streaming]
    if refusal is not None:
        raise StreamError(f"refusing to listen on {refusal}")
    try:
        return zenoh.open(hub_config(ep)), "hub"
    except zenoh.ZError as e:
        if "in use" not in str(e):
            raise StreamError(f"cannot listen on {ep}: {e}") from None
    return open_client(ep), "client"


class SessionOwner:
    """Owns ``self.session``: closes it once, and as a context manager on exit."""

    session: zenoh.Session

    def close(self) -> None:
        """Close the session (idempotent)."""
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
