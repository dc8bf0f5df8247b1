"""Helpers for the deployment tests: free loopback ports, zenoh clients, service processes."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _zenoh_client(port: int, user: str | None = None, password: str | None = None,
                 timeout: float = 20.0) -> zenoh.Session:
    """A client of the router on 127.0.0.1:port (retried until the router is up)."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    if user is not None:
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    end = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(c)
        except zenoh.ZError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)


@contextlib.contextmanager
def _running_services(cfg: Path, names: list[str], run_dir: Path,
                     identities: dict[str, tuple[str, str]] | None = None
                     ) -> Iterator[list[subprocess.Popen]]:
    """`rockwalk service NAME --config cfg` for each name, as processes (stderr into
    run_dir/NAME.log); identities: service -> (zenoh user, password)."""
    procs: list[subprocess.Popen] = []
    try:
        for name in names:
            env = dict(os.environ, RW_RUN_DIR=str(run_dir))
            if identities and name in identities:
                env["RW_ZENOH_USER"], env["RW_ZENOH_PASSWORD"] = identities[name]
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "cli.main", "service", name, "--config", str(cfg)],
                env=env, stdout=subprocess.DEVNULL, stderr=open(run_dir / f"{name}.log", "w")))
            time.sleep(0.5)
        yield procs
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


@pytest.fixture
def free_port():
    return _free_port


@pytest.fixture
def zenoh_client():
    return _zenoh_client


@pytest.fixture
def running_services():
    return _running_services
