"""deploy/: every file parses, and what can be checked without a cloud account holds.

The cluster launcher config passes Ray's own schema, every ``ray start`` is one Ray's CLI
parses, the RayJob's entrypoint is a ``legbots submit`` the CLI accepts on a campaign the
repository ships (tests/services/test_multinode.py runs it on a three-node cluster), the
Dockerfile installs as README.md says, the images agree with the pinned versions, every
port a manifest opens is named in its header, and the Grafana dashboard queries only
metrics legbots exports. The zenoh router config is run for real: TLS viewers get the
stream and cannot publish into it (tests/services/test_monitoring.py scrapes a real
Prometheus with deploy/monitoring/prometheus.yml).
"""

from __future__ import annotations

import ast
import json
import re
import shlex
import shutil
import subprocess
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
IMAGE_DIR = "/opt/legbots"
"""Where deploy/Dockerfile puts the repository in the image."""


def load_yaml(name: str) -> Any:
    return yaml.safe_load((DEPLOY / name).read_text())


def version() -> str:
    return str(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"])


def pinned(package: str) -> str:
    for line in (REPO / "constraints.txt").read_text().splitlines():
        if line.lower().startswith(package.lower() + "=="):
            return line.split("==", 1)[1]
    raise AssertionError(f"{package} is not pinned in constraints.txt")


def test_every_file_of_deploy_parses() -> None:
    import zenoh

    kinds: dict[str, int] = {}
    for f in sorted(p for p in DEPLOY.rglob("*") if p.is_file()):
        text = f.read_text()
        if f.suffix in (".yaml", ".yml"):
            docs = [d for d in yaml.safe_load_all(text) if d is not None]
            assert docs and all(isinstance(d, dict) for d in docs), f
        elif f.suffix == ".json":
            assert isinstance(json.loads(text), dict), f
        elif f.suffix == ".json5":
            zenoh.Config.from_json5(text)  # zenoh's own parser; it refuses unknown keys
        elif f.name == "Dockerfile":
            assert dockerfile_instructions(text)[0][0] == "FROM", f
        elif f.suffix != ".md":
            pytest.fail(f"{f}: a deploy file this test does not parse")
        kinds[f.suffix or f.name] = kinds.get(f.suffix or f.name, 0) + 1
    assert {".yaml", ".json", ".json5", "Dockerfile", ".md"} <= set(kinds), kinds


def test_the_cluster_launcher_config_passes_rays_schema() -> None:
    from ray.autoscaler._private.util import prepare_config, validate_config

    config = load_yaml("ray/cluster.yaml")
    validate_config(prepare_config(config))  # what `ray up` checks first
    assert config["available_node_types"][config["head_node_type"]]["resources"] == {"CPU": 0}
    broken = {**config, "head_node_typo": 1}
    with pytest.raises(Exception, match="head_node_typo"):  # the check can fail
        validate_config(prepare_config(broken))


def ray_start_args(command: str) -> list[list[str]]:
    """The arguments of every ``ray start`` in a shell command line."""
    found = []
    for part in re.split(r"[;&|]+", command):
        words = shlex.split(part)
        if words[:2] == ["ray", "start"]:
            found.append(words[2:])
    return found


def test_every_ray_start_is_one_rays_cli_accepts() -> None:
    from ray.scripts.scripts import start

    config = load_yaml("ray/cluster.yaml")
    commands = [*config["head_start_ray_commands"], *config["worker_start_ray_commands"]]
    runs = [args for c in commands for args in ray_start_args(c)]
    cluster = load_yaml("kuberay/raycluster.yaml")["spec"]
    groups = [cluster["headGroupSpec"], *cluster["workerGroupSpecs"]]
    runs += [[f"--{k}={v}" for k, v in g["rayStartParams"].items()] for g in groups]
    assert len(runs) == 2 + len(groups)
    for args in runs:
        start.make_context("ray start", list(args))  # a bad flag raises here
    with pytest.raises(Exception, match="no-such"):
        start.make_context("ray start", ["--no-such-flag"])
    heads = [a for a in runs if "--head" in a]
    assert heads and all("--num-cpus=0" in a and "--dashboard-host=127.0.0.1" in a
                         for a in heads), "the head: no evaluators, dashboard on loopback"
    assert all("--metrics-export-port=8080" in a for a in runs), "Prometheus scrapes 8080"


def rayjob_entrypoint() -> list[str]:
    return shlex.split(load_yaml("kuberay/rayjob.yaml")["spec"]["entrypoint"])


def test_the_rayjob_runs_legbots_submit_on_a_shipped_campaign() -> None:
    """The CLI parses the entrypoint, its file is in the image, it validates, and its
    --workers are the RayCluster's evaluator CPUs."""
    from legbots_core.experiment.campaign import load_runs
    from services.cli.app import load
    from services.cli.validate_cmd import check_run

    job = load_yaml("kuberay/rayjob.yaml")
    cluster = load_yaml("kuberay/raycluster.yaml")
    assert job["spec"]["clusterSelector"] == {"ray.io/cluster": cluster["metadata"]["name"]}
    argv = rayjob_entrypoint()
    assert argv[:2] == ["legbots", "submit"]
    env = {"LEGBOTS_RAY_NODE_IP": "10.0.0.5"}
    args = [re.sub(r"\$(\w+)", lambda m: env[m.group(1)], a) for a in argv[2:]]
    ctx = load("submit").make_context("submit", list(args))  # options legbots really has
    params = ctx.params
    assert params["stream"] == "tcp/10.0.0.5:7447" and params["quiet"]
    file = Path(str(params["file"]))
    assert file.is_relative_to(IMAGE_DIR)
    local = REPO / file.relative_to(IMAGE_DIR)
    runs = load_runs(local)
    assert len(runs) > 1, "a campaign"
    for run in runs:
        check_run(run, {})
    workers = sum(int(g["replicas"]) * int(g["template"]["spec"]["containers"][0]["resources"]
                                           ["limits"]["cpu"])
                  for g in cluster["spec"]["workerGroupSpecs"])
    assert params["workers"] == workers


def dockerfile_instructions(text: str) -> list[tuple[str, str]]:
    """(instruction, arguments) of a Dockerfile, continuation lines joined."""
    out, pending = [], ""
    for line in text.splitlines():
        if not pending and (not line.strip() or line.lstrip().startswith("#")):
            continue
        pending += line.rstrip("\\").strip() + " "
        if not line.endswith("\\"):
            word, _, rest = pending.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
            pending = ""
    return out


def readme_install() -> list[str]:
    """The commands of README.md's "Installing without make" block."""
    text = (REPO / "README.md").read_text()
    block = text.split("Installing without make", 1)[1].split("```sh\n", 1)[1]
    return [ln.strip() for ln in block.split("```", 1)[0].splitlines() if ln.strip()]


def test_the_dockerfile_installs_as_the_readme_says() -> None:
    steps = dockerfile_instructions((DEPLOY / "Dockerfile").read_text())
    runs = [" ".join(shlex.split(arg.replace("--no-cache-dir ", ""))) for i, arg in steps
            if i == "RUN" and ("venv" in arg or "pip" in arg)]
    readme = [" ".join(shlex.split(c)) for c in readme_install()]
    assert runs == readme
    assert ("WORKDIR", IMAGE_DIR) in steps
    copied = {shlex.split(arg)[-1].rstrip("/") for i, arg in steps if i == "COPY"}
    packages = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]["find"]["include"]
    assert {p.rstrip("*") for p in packages} | {"experiments", "deploy", "."} <= copied
    # setup.py builds the C step loop; without it the image would run the Python loop.
    assert any("setup.py" in shlex.split(arg) for i, arg in steps if i == "COPY")
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert "s3fs" in " ".join(extras["s3"]), "the image reads S3 stores"


def test_the_images_are_the_projects_and_the_pinned_zenoh() -> None:
    images = re.findall(r"image:\s*(\S+)", "".join(
        (DEPLOY / f).read_text() for f in ("ray/cluster.yaml", "kuberay/raycluster.yaml",
                                           "kuberay/rayjob.yaml")))
    ours = {i for i in images if "legbots" in i}
    assert ours == {f"REGISTRY/legbots:{version()}"}
    zenoh_images = {i for i in images if i.startswith("eclipse/zenoh")}
    assert zenoh_images == {f"eclipse/zenoh:{pinned('eclipse-zenoh')}"}
    cluster = load_yaml("kuberay/raycluster.yaml")
    assert cluster["spec"]["rayVersion"] == pinned("ray")


def header(path: Path) -> str:
    """The comment block a config file opens with."""
    lines = []
    for line in path.read_text().splitlines():
        if not line.startswith(("#", "//")):
            break
        lines.append(line)
    return "\n".join(lines)


def test_every_port_a_manifest_opens_is_named_in_its_header() -> None:
    for name in ("kuberay/raycluster.yaml", "ray/cluster.yaml", "zenoh/router.json5",
                 "monitoring/prometheus.yml"):
        text = (DEPLOY / name).read_text()
        ports = {int(p) for p in re.findall(r"containerPort:\s*(\d+)", text)}
        ports |= {int(p) for p in re.findall(r"-port[=\s:\"]+(\d+)", text)}
        ports |= {int(p) for p in re.findall(r"(?:tcp|tls)/[^\"\s]*:(\d+)", text)}
        ports |= {int(p) for p in re.findall(r"listen-address=\S+:(\d+)", text)}
        assert ports, name
        top = header(DEPLOY / name)
        assert "Ports" in top, name
        missing = [p for p in ports if not re.search(rf"\b{p}\b", top)]
        assert not missing, f"{name} opens {missing} without saying why"
    job = header(DEPLOY / "kuberay/rayjob.yaml") + header(DEPLOY / "kuberay/podmonitor.yaml")
    assert job.count("Opens no port") == 2


def exported_metrics() -> set[str]:
    """The names Ray's Prometheus endpoint gives the metrics services/ defines (a Counter
    ``x`` is ``ray_x_total``, a Histogram ``ray_x_bucket``, ``_sum`` and ``_count``, a
    Gauge ``ray_x``), read from the source, where they are defined."""
    suffixes = {"Counter": ("_total",), "Histogram": ("_bucket", "_sum", "_count"),
                "Gauge": ("",)}
    names = set()
    for f in (REPO / "services").rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                    and node.func.id in suffixes and node.args \
                    and isinstance(node.args[0], ast.Constant):
                names |= {f"ray_{node.args[0].value}{s}" for s in suffixes[node.func.id]}
    return names


def dashboard_queries() -> list[str]:
    dash = json.loads((DEPLOY / "monitoring/grafana/legbots_grafana_dashboard.json").read_text())
    return [t["expr"] for p in dash["panels"] for t in p["targets"]]


def test_the_grafana_dashboard_queries_only_metrics_legbots_exports() -> None:
    exported = exported_metrics()
    assert {"ray_legbots_evaluations_total", "ray_legbots_best_score",
            "ray_legbots_evaluation_seconds_bucket"} <= exported, exported
    queried = {m for q in dashboard_queries() for m in re.findall(r"ray_legbots_\w+", q)}
    assert queried <= exported, queried - exported
    families = {re.sub(r"_(total|bucket|sum|count)$", "", m) for m in exported}
    shown = {re.sub(r"_(total|bucket|sum|count)$", "", m) for m in queried}
    assert shown == families, "every legbots metric has a panel"
    readme = set(re.findall(r"ray_legbots_\w+", (REPO / "README.md").read_text()))
    assert {m for m in exported if not m.endswith(("_bucket", "_sum", "_count"))} <= readme


def test_the_prometheus_config_passes_promtool(tmp_path: Path) -> None:
    promtool = shutil.which("promtool")
    if promtool is None:
        pytest.skip("promtool is not installed (Debian: apt-get install prometheus)")
    text = (DEPLOY / "monitoring/prometheus.yml").read_text()
    token = tmp_path / "auth_token"
    token.write_text("t\n")
    f = tmp_path / "prometheus.yml"
    f.write_text(text.replace("/home/ray/.ray/auth_token", str(token)))
    out = subprocess.run([promtool, "check", "config", str(f)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    f.write_text(text.replace("scrape_configs", "scrape_config"))
    assert subprocess.run([promtool, "check", "config", str(f)],
                          capture_output=True).returncode != 0


# --- the zenoh router, for real -------------------------------------------------------------

def make_certificates(d: Path) -> None:
    """A CA, the router's certificate (for localhost) and a viewer's, as README's step 7."""
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj",
        "/CN=legbots viewers CA", "-keyout", "ca.key", "-out", "ca.pem")
    for name, ext in (("router", "subjectAltName=DNS:localhost,IP:127.0.0.1"),
                      ("viewer", "extendedKeyUsage=clientAuth")):
        (d / f"{name}.ext").write_text(ext + "\n")
        run("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={name}", "-keyout",
            f"{name}.key", "-out", f"{name}.csr")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-days", "1", "-extfile", f"{name}.ext", "-out", f"{name}.pem")


def test_the_router_relays_the_hub_to_tls_viewers_who_cannot_publish(tmp_path: Path) -> None:
    """deploy/zenoh/router.json5 as zenohd runs it, only its paths and ports changed: a
    viewer with a certificate gets the hub's publications and a worker's geometry; what it
    publishes never reaches the hub; a viewer without a certificate is not let in."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    import zenoh

    from services import streaming as st
    from tests.support import free_endpoint, free_port, wait_for

    make_certificates(tmp_path)
    config = zenoh.Config.from_json5((DEPLOY / "zenoh/router.json5").read_text())
    port = free_port()
    hub_ep = free_endpoint()
    config.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    config.insert_json5("connect/endpoints", json.dumps([hub_ep]))  # zenohd -e
    for key, file in (("listen_certificate", "router.pem"), ("listen_private_key", "router.key"),
                      ("root_ca_certificate", "ca.pem")):
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(str(tmp_path / file)))
    # The router starts first, as the head's sidecar does before any campaign: it keeps
    # trying the hub's address and joins the hub once a run listens there.
    router = zenoh.open(config)
    opts = (f"root_ca_certificate_file={tmp_path / 'ca.pem'};"
            f"connect_certificate_file={tmp_path / 'viewer.pem'};"
            f"connect_private_key_file={tmp_path / 'viewer.key'};enable_mtls=true")
    try:
        with pytest.raises(st.StreamError):  # no viewer certificate: refused
            st.open_client(f"tls/localhost:{port}#root_ca_certificate_file="
                           f"{tmp_path / 'ca.pem'}").close()
        viewer = st.open_client(f"tls/localhost:{port}#{opts}")
        got = viewer.declare_subscriber("legbots/**", zenoh.handlers.FifoChannel(256))
        with st.RunStream("run-a", hub_ep) as hub:
            worker = st.open_client(hub.endpoint)
            try:
                heard = hub.session.declare_subscriber("legbots/**",
                                                       zenoh.handlers.FifoChannel(256))
                served = worker.declare_queryable(
                    "legbots/geometry/abc", zenoh.handlers.FifoChannel(8))

                def joined() -> bool:  # the router reached the hub: the viewer hears it
                    hub.session.put("legbots/runs/run-a/warm", "warm")
                    time.sleep(0.1)
                    return "warm" in drain(got)

                assert wait_for(joined, 20.0), "the router never joined the hub"
                time.sleep(0.3)
                drain(got)
                drain(heard)
                for k in range(5):
                    hub.session.put("legbots/runs/run-a/progress", f"p{k}")
                    viewer.put("legbots/runs/run-a/progress", "forged")
                    time.sleep(0.05)
                replies = viewer.get("legbots/geometry/abc", timeout=3.0)
                query = wait_for(served.try_recv, 5.0)
                if query is not None:
                    query.reply("legbots/geometry/abc", b"LBGM")
                    query.drop()
                answers = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
                time.sleep(0.5)
                received = [p for p in drain(got) if p != "warm"]
                forged = [p for p in drain(heard) if p == "forged"]
            finally:
                worker.close()
        viewer.close()
    finally:
        router.close()
    assert received.count("forged") <= 5 and [p for p in received if p != "forged"] == [
        f"p{k}" for k in range(5)]
    assert answers == [b"LBGM"], "a viewer fetches geometry through the router"
    assert forged == [], "a viewer's puts are dropped at the router"


def drain(sub: Any) -> list[str]:
    out = []
    while (s := sub.try_recv()) is not None:
        out.append(s.payload.to_bytes().decode())
    return out


def test_viewers_endpoint_options_are_those_of_the_readme() -> None:
    """The README's view command names the router's port and the files step 7 makes."""
    text = (DEPLOY / "README.md").read_text()
    views = re.findall(r"legbots view [^\n]*--connect '([^']+)'", text)
    assert views, "the README shows how a viewer connects"
    for ep in views:
        assert ep.startswith("tls/") and ":7448#" in ep
        for key in ("root_ca_certificate_file=", "connect_certificate_file=",
                    "connect_private_key_file=", "enable_mtls=true"):
            assert key in ep, (ep, key)
    router = (DEPLOY / "zenoh/router.json5").read_text()
    for file in re.findall(r'"/etc/zenoh/tls/([\w.]+)"', router):
        assert f"{file}" in text.split("## 7", 1)[1], f"step 7 makes {file}"


def test_the_launchers_job_runs_the_rayjobs_entrypoint() -> None:
    """README step 5: the ``ray job submit`` of the launcher's cluster runs the RayJob's
    command (another --workers), through a shell that expands the head's address:
    ``ray job submit`` quotes each word it is given (shlex.join), so a bare
    ``$LEGBOTS_RAY_NODE_IP`` would reach the job unexpanded."""
    text = (DEPLOY / "README.md").read_text()
    (inner,) = re.findall(r"ray job submit [^\n]*-- \\\n\s*bash -c '([^']+)'", text)
    job = rayjob_entrypoint()

    def without_workers(argv: list[str]) -> list[str]:
        k = argv.index("--workers")
        return argv[:k] + argv[k + 2:]

    assert without_workers(shlex.split(inner)) == without_workers(job)
    assert shlex.join(["bash", "-c", inner]).endswith(f"'{inner}'")  # one word for bash
