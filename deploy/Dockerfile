# The legbots image: Ray head and worker nodes, Ray Job drivers and the RayJob submitter
# all run it (deploy/README.md). Build from the repository root:
#   docker build -f deploy/Dockerfile -t REGISTRY/legbots:0.1.0 .
# It installs the project exactly as README.md ("Installing without make") does: a
# virtual environment, then pip with the versions of constraints.txt (the set CI
# passed with). tests/deploy/test_deploy.py holds the RUN steps to the README's.
#
# Ports: the image opens none by itself. The Ray and zenoh ports are opened by the
# cluster configs (deploy/ray/cluster.yaml, deploy/kuberay/*.yaml), which list them.
FROM python:3.11-slim-bookworm

# wget: KubeRay's readiness and liveness probes call it; rsync and openssh-client: the
# Ray cluster launcher syncs files into the container with them; prometheus: the
# launcher's head runs it beside Ray (deploy/README.md, step 6; not started here);
# gcc and libc6-dev: pip builds the simulation's C step loop (setup.py; the image's
# Python already has its headers).
RUN apt-get update \
    && apt-get install -y --no-install-recommends wget rsync openssh-client prometheus \
       gcc libc6-dev \
    && rm -rf /var/lib/apt/lists/*

# Ray's images run as "ray" (uid 1000) in /home/ray; KubeRay and the launcher expect it.
RUN useradd --create-home --uid 1000 --shell /bin/bash ray \
    && mkdir -p /opt/legbots && chown ray:ray /opt/legbots
USER ray
WORKDIR /opt/legbots

COPY --chown=ray:ray pyproject.toml setup.py constraints.txt README.md ./
COPY --chown=ray:ray legbots_core legbots_core
COPY --chown=ray:ray components components
COPY --chown=ray:ray store store
COPY --chown=ray:ray services services
COPY --chown=ray:ray experiments experiments
COPY --chown=ray:ray deploy deploy

RUN python3 -m venv .venv
RUN .venv/bin/python -m pip install --no-cache-dir -c constraints.txt pip
RUN .venv/bin/python -m pip install --no-cache-dir -c constraints.txt -e '.[s3]'

# `ray`, `legbots` and `python` of the virtual environment first on PATH: `ray start`
# (KubeRay, the launcher) and every Ray worker then run the pinned versions.
ENV PATH=/opt/legbots/.venv/bin:$PATH \
    OPENBLAS_NUM_THREADS=1 \
    RAY_USAGE_STATS_ENABLED=0
RUN legbots --version && ray --version
