"""Headless Chromium driven over the DevTools protocol (the browser tests' one helper)."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tests.support import free_port

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class Page:
    """One page: ``call`` a DevTools method; events seen meanwhile are kept in ``events``."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.events: list[dict[str, Any]] = []
        self._ids = iter(range(1, 10**6))

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        k = next(self._ids)
        self.ws.send(json.dumps({"id": k, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=30))
            if msg.get("id") == k:
                return dict(msg.get("result", {}))
            if "method" in msg:
                self.events.append(msg)

    def evaluate(self, expression: str) -> Any:
        got = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return got.get("result", {}).get("value")

    def errors(self) -> list[str]:
        """Console errors and uncaught exceptions seen so far."""
        out = []
        for e in self.events:
            p = e.get("params", {})
            if e["method"] == "Runtime.exceptionThrown":
                out.append(str(p.get("exceptionDetails", {}).get("text")))
            elif e["method"] == "Runtime.consoleAPICalled" and p.get("type") == "error":
                out.append(" ".join(str(a.get("value", a.get("description")))
                                    for a in p.get("args", [])))
            elif e["method"] == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append(str(p["entry"].get("text")))
        return out


@contextmanager
def chromium(profile: Path, timeout_s: float = 30.0) -> Iterator[Page]:
    """A headless Chromium with one blank page, console and log events on."""
    from websockets.sync.client import connect  # a dependency of viser

    assert CHROMIUM is not None
    cdp = free_port()
    browser = subprocess.Popen(
        [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", f"--user-data-dir={profile}",
         "--window-size=1280,800", f"--remote-debugging-port={cdp}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + timeout_s
        pages: list[dict[str, Any]] = []
        while not pages and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{cdp}/json/list", timeout=1) as r:
                    pages = [p for p in json.load(r) if p.get("type") == "page"]
            except OSError:
                time.sleep(0.2)
        assert pages, "chromium did not open its DevTools port"
        with connect(pages[0]["webSocketDebuggerUrl"], max_size=2**26) as ws:
            page = Page(ws)
            page.call("Runtime.enable")
            page.call("Log.enable")
            page.call("Page.enable")
            yield page
    finally:
        browser.terminate()
        try:
            browser.wait(10)
        except subprocess.TimeoutExpired:
            browser.kill()
            browser.wait()
