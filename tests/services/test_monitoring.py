"""A real Prometheus, configured by deploy/monitoring/prometheus.yml, scrapes the local Ray
and answers every query of the Grafana dashboard (skipped without Prometheus: Debian's
``apt-get install prometheus``)."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path
from typing import Any

import pytest
import yaml

from services import actors
from services.evaluation import EvalRequest
from tests.support import free_port

REPO = Path(__file__).resolve().parents[2]
MONITORING = REPO / "deploy" / "monitoring"


def query(base: str, expr: str) -> list[Any]:
    url = f"{base}/api/v1/query?" + urllib.parse.urlencode({"query": expr})
    answer = json.loads(urllib.request.urlopen(url, timeout=5).read())
    assert answer["status"] == "success", (expr, answer)
    return list(answer["data"]["result"])


def prometheus_config(tmp_path: Path, metrics_port: int) -> Path:
    """deploy/monitoring/prometheus.yml with this machine's paths: the targets file (Ray's
    lists every cluster of the machine; this one the session's node) and the token. It
    scrapes every second instead of ten, the only other change."""
    config = yaml.safe_load((MONITORING / "prometheus.yml").read_text())
    config["global"]["scrape_interval"] = "1s"
    (job,) = config["scrape_configs"]
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps([{"labels": {"job": "ray"},
                                    "targets": [f"127.0.0.1:{metrics_port}"]}]))
    job["file_sd_configs"] = [{"files": [str(targets)]}]
    token = Path.home() / ".ray" / "auth_token"
    if token.is_file():
        job["authorization"]["credentials_file"] = str(token)
    else:  # a Ray without token auth
        del job["authorization"]
    out = tmp_path / "prometheus.yml"
    out.write_text(yaml.safe_dump(config))
    return out


@pytest.mark.slow
def test_prometheus_scrapes_legbots_metrics_and_the_dashboard_queries_answer(
        ray_cluster: Any, tmp_path: Path) -> None:
    binary = shutil.which("prometheus")
    if binary is None:
        pytest.skip("prometheus is not installed (Debian: apt-get install prometheus)")
    import ray

    rid = f"prom-{time.time_ns()}"
    pool = actors.EvaluatorPool(rid, 1, store_root=str(tmp_path / "store"))
    try:  # two evaluations of one robot: a miss, then a hit
        out = pool.run([EvalRequest(f"c{k}", "r01", {}, {}, "walk", 0.2, {"backlash": False})
                        for k in range(2)])
        pool.set_best(min(r.score for r in out.values()))
    finally:
        pool.close()
    metrics_port = next(n["MetricsExportPort"] for n in ray.nodes() if n["Alive"])
    port = free_port()
    prom = subprocess.Popen([binary, f"--config.file={prometheus_config(tmp_path, metrics_port)}",
                             f"--web.listen-address=127.0.0.1:{port}",
                             f"--storage.tsdb.path={tmp_path / 'data'}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline, found = time.monotonic() + 90, []
        while time.monotonic() < deadline and not found:
            time.sleep(1)
            try:
                found = query(base, f'ray_legbots_best_score{{run="{rid}"}}') and query(
                    base, f'ray_legbots_robot_cache_hits_total{{run="{rid}"}}')
            except OSError:  # not listening yet
                found = []
        assert found, "Prometheus never scraped legbots' metrics"
        time.sleep(3)  # a few samples for rate()
        dash = json.loads((MONITORING / "grafana/legbots_grafana_dashboard.json").read_text())
        empty = []
        for panel in dash["panels"]:
            for target in panel["targets"]:
                expr = target["expr"].replace("$__rate_interval", "30s").replace(
                    '=~"$run"', f'="{rid}"')
                if not query(base, expr):
                    empty.append((panel["title"], expr))
        assert not empty, empty
    finally:
        prom.terminate()
        prom.communicate(timeout=30)
