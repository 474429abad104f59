"""A real local Ray cluster for the study tests (imported by test_study_ray.py and the benchmark).

``ray start --head --block`` runs in its own process group; stopping the cluster ends that
group (the head and the workers it spawned), never other Ray processes on the machine.
Ray 2.5x+ refuses to start a cluster without an authentication token (token auth is its
default): the cluster gets a fresh token in its own temporary folder, and ``RAY_AUTH_TOKEN_PATH``
names it in this process's environment while the cluster runs, so every client started from
here (``pyfu study --address``) presents it. Nothing is written to ``~/.ray``.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from collections.abc import Iterator
from pathlib import Path

RAY = Path(sys.executable).with_name("ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def local_ray_cluster(num_cpus: int = 2, timeout_s: float = 120) -> Iterator[str]:
    """``ray start --head --num-cpus N`` on 127.0.0.1; yields its address; stops it after."""
    port = free_port()
    temp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # short: Ray's socket paths are length-limited
    token = Path(temp) / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    saved = os.environ.get("RAY_AUTH_TOKEN_PATH")
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)  # the clients started while the cluster runs
    env = dict(os.environ, OMP_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0")
    command = [sys.executable, str(RAY), "start", "--head", "--block", f"--num-cpus={num_cpus}", "--num-gpus=0",
               "--node-ip-address=127.0.0.1", f"--port={port}", "--include-dashboard=false", f"--temp-dir={temp}",
               "--disable-usage-stats"]
    head = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if head.poll() is not None:
                raise RuntimeError(f"ray start exited {head.returncode}: {head.stdout.read()[-3000:]}")
            status = subprocess.run([sys.executable, str(RAY), "status", f"--address={address}"], env=env,
                                    capture_output=True, text=True)
            if status.returncode == 0 and "CPU" in status.stdout:
                break
            if time.monotonic() > deadline:
                raise RuntimeError(f"the Ray cluster at {address} did not come up in {timeout_s} s")
            time.sleep(1)
        yield address
    finally:
        stop_group(head)
        shutil.rmtree(temp, ignore_errors=True)
        if saved is None:
            os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        else:
            os.environ["RAY_AUTH_TOKEN_PATH"] = saved


def stop_group(process: subprocess.Popen, grace_s: float = 5) -> None:
    """End ``process`` and its process group: SIGTERM, then SIGKILL after ``grace_s``."""
    try:
        os.killpg(process.pid, signal.SIGTERM)
        process.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=grace_s)
    except ProcessLookupError:
        pass
    try:
        os.killpg(process.pid, signal.SIGKILL)  # workers left in the group
    except ProcessLookupError:
        pass
