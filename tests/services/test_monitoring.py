"""Monitoring as deploy/ sets it up, with a real Prometheus (skipped without one: Debian's
``apt-get install prometheus``): deploy/monitoring/prometheus.yml finds the nodes of a
``legbots submit`` through the targets file Ray writes, the run's dashboard detects that
Prometheus (``RAY_PROMETHEUS_HOST``: the Metrics tab's check), and every query of the
Grafana dashboard answers with the run's series."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.support import TINY, free_port

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
MONITORING = REPO / "deploy" / "monitoring"
BIN = Path(sys.executable).parent
EXPERIMENT = TINY.replace('name = "tiny"', 'name = "monitored"').replace(
    "max_evaluations = 15", "max_evaluations = 200")
"""Longer than the test needs: it is stopped (Ctrl-C) once every query answers."""


def get(url: str, token: Path | None = None) -> tuple[int, Any]:
    headers = {"Authorization": f"Bearer {token.read_text().strip()}"} \
        if token is not None and token.is_file() else {}
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers),
                                    timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, None
    except (OSError, ValueError):
        return 0, None


def query(base: str, expr: str) -> list[Any]:
    status, answer = get(f"{base}/api/v1/query?" + urllib.parse.urlencode({"query": expr}))
    assert status == 200 and answer["status"] == "success", (expr, status, answer)
    return list(answer["data"]["result"])


def prometheus_config(tmp_path: Path, ray_tmp: Path, token: Path) -> Path:
    """deploy/monitoring/prometheus.yml with this machine's paths: the targets file of the
    run's Ray temp dir (the deploy's is /tmp/ray's) and the token. It scrapes every second
    instead of ten, the only other change."""
    config = yaml.safe_load((MONITORING / "prometheus.yml").read_text())
    config["global"]["scrape_interval"] = "1s"
    (job,) = config["scrape_configs"]
    (files,) = job["file_sd_configs"]
    (name,) = files["files"]
    assert name.startswith("/tmp/ray/")
    files["files"] = [str(ray_tmp / "ray" / name.removeprefix("/tmp/ray/"))]
    if token.is_file():
        job["authorization"]["credentials_file"] = str(token)
    else:  # a Ray without token auth
        del job["authorization"]
    out = tmp_path / "prometheus.yml"
    out.write_text(yaml.safe_dump(config))
    return out


def test_prometheus_finds_a_runs_nodes_the_dashboard_finds_prometheus_and_the_queries_answer(
        tmp_path: Path) -> None:
    binary = shutil.which("prometheus")
    if binary is None:
        pytest.skip("prometheus is not installed (Debian: apt-get install prometheus)")
    ray_tmp = Path(tempfile.mkdtemp(prefix="lbmo-", dir="/tmp"))  # short: Ray's socket paths
    prom_port, dash_port = free_port(), free_port()
    base = f"http://127.0.0.1:{prom_port}"
    exp = tmp_path / "monitored.toml"
    exp.write_text(EXPERIMENT)
    home = tmp_path / "home"  # Ray keeps the run's token in ~/.ray
    home.mkdir()
    token = home / ".ray" / "auth_token"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["HOME"] = str(home)
    # Ray reports metrics every second instead of ten (its config, from the environment).
    env.update(RAY_TMPDIR=str(ray_tmp), RAY_PROMETHEUS_HOST=base,
               RAY_metrics_report_interval_ms="1000", PYTHONPATH=os.pathsep.join(sys.path))
    run = subprocess.Popen([str(BIN / "legbots"), "submit", str(exp), "--store",
                            str(tmp_path / "store"), "--dashboard-port", str(dash_port),
                            "--quiet"], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    prom: subprocess.Popen[bytes] | None = None
    try:
        # Prometheus starts once Ray has written its targets file (after `ray start`, as on
        # a head), and then follows the file as Ray rewrites it.
        deadline = time.monotonic() + 120
        while not list((ray_tmp / "ray").glob("session_*/prom_metrics_service_discovery.json")):
            assert run.poll() is None and time.monotonic() < deadline, "no targets file"
            time.sleep(0.2)
        config = prometheus_config(tmp_path, ray_tmp, token)
        prom = subprocess.Popen([binary, f"--config.file={config}",
                                 f"--web.listen-address=127.0.0.1:{prom_port}",
                                 f"--storage.tsdb.path={tmp_path / 'data'}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        dash = json.loads((MONITORING / "grafana/legbots_grafana_dashboard.json").read_text())
        detected, empty, health = False, ["not asked yet"], None
        while run.poll() is None and (empty or not detected):
            time.sleep(1.0)
            if not detected:  # what the Metrics tab asks the dashboard
                health, _ = get(f"http://127.0.0.1:{dash_port}/api/prometheus_health", token)
                detected = health == 200
            try:  # every panel's query, on the run's series
                empty = [(p["title"], t["expr"]) for p in dash["panels"] for t in p["targets"]
                         if not query(base, t["expr"].replace("$__rate_interval", "30s")
                                      .replace('=~"$run"', '=~"monitored-.*"'))]
            except AssertionError:  # Prometheus is not serving yet
                empty = ["Prometheus not serving"]
        targets = get(f"{base}/api/v1/targets")[1]
        run.send_signal(signal.SIGINT)  # enough seen: Ctrl-C, a resumable stop
        out, _ = run.communicate(timeout=120)
        assert detected, f"the dashboard did not detect Prometheus (status {health})"
        assert not empty, (empty, json.dumps(targets)[:2000], out[-1500:])
        ups = [t["health"] for t in targets["data"]["activeTargets"]]
        assert ups and set(ups) == {"up"}, targets  # every node Ray listed, scraped
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
        if prom is not None:
            prom.terminate()
            prom.communicate(timeout=30)
        shutil.rmtree(ray_tmp, ignore_errors=True)
