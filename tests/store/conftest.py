"""Store fixtures: a fresh store on a local root and on an S3 root (a local moto server)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from store.artifacts import Store, open_store
from tests.support import free_port

BUCKET = "legbots-test"
CREDENTIALS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
               "AWS_DEFAULT_REGION": "us-east-1"}


@pytest.fixture(scope="session")
def s3_endpoint() -> Iterator[str]:
    """A moto S3 server process on 127.0.0.1 with an empty bucket; skipped if it cannot start."""
    try:
        import boto3
        import s3fs  # noqa: F401
    except ImportError as e:
        pytest.skip(f"S3 root tests need boto3 and s3fs: {e}")
    port = free_port()
    endpoint = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p",
                             str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20.0
        while True:
            try:
                urllib.request.urlopen(f"{endpoint}/moto-api/", timeout=1.0).close()
                break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    pytest.skip(f"moto server did not start on {endpoint} "
                                f"(exit status {proc.poll()})")
                time.sleep(0.1)
        boto3.client("s3", endpoint_url=endpoint, **_boto_credentials()).create_bucket(
            Bucket=BUCKET)
        yield endpoint
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _boto_credentials() -> dict[str, str]:
    return {"aws_access_key_id": CREDENTIALS["AWS_ACCESS_KEY_ID"],
            "aws_secret_access_key": CREDENTIALS["AWS_SECRET_ACCESS_KEY"],
            "region_name": CREDENTIALS["AWS_DEFAULT_REGION"]}


def s3_options(endpoint: str) -> dict[str, object]:
    """fsspec storage options for the moto server."""
    return {"client_kwargs": {"endpoint_url": endpoint}, "key": CREDENTIALS["AWS_ACCESS_KEY_ID"],
            "secret": CREDENTIALS["AWS_SECRET_ACCESS_KEY"]}


@pytest.fixture(params=["local", "s3"])
def store_url(request: pytest.FixtureRequest,
              tmp_path: Path) -> Iterator[tuple[str, dict[str, str]]]:
    """(root URL, environment for child processes) of a fresh, empty root."""
    if request.param == "local":
        yield str(tmp_path / "store"), {}
        return
    endpoint = request.getfixturevalue("s3_endpoint")
    name = request.node.name.replace("[", "-").replace("]", "")
    prefix = f"s3://{BUCKET}/{name}-{time.time_ns()}"
    env = {**CREDENTIALS, "LEGBOTS_STORE_OPTIONS": json.dumps(s3_options(endpoint))}
    yield prefix, env


@pytest.fixture
def store(store_url: tuple[str, dict[str, str]]) -> Store:
    """A fresh store on each kind of root."""
    url, env = store_url
    if not env:
        return open_store(url)
    return open_store(url, json.loads(env["LEGBOTS_STORE_OPTIONS"]))


@pytest.fixture
def local_store(tmp_path: Path) -> Store:
    """A fresh store on a local root."""
    return open_store(tmp_path / "store")


def child_env(extra: dict[str, str]) -> dict[str, str]:
    """The environment for a child Python process running the repository's code."""
    root = str(Path(__file__).resolve().parents[2])
    return {**os.environ, **extra, "PYTHONPATH": root}


@pytest.fixture
def s3_store(s3_endpoint: str, request: pytest.FixtureRequest) -> Store:
    """A fresh store on the S3 root only."""
    return open_store(f"s3://{BUCKET}/{request.node.name}-{time.time_ns()}",
                      s3_options(s3_endpoint))
