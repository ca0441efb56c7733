"""The README's entry point: ``ray job submit`` of the smoke recipe against a ``ray start`` head.

The head binds 127.0.0.1 on free ports with its own temp dir, runs with
``--block`` in its own process group, and is stopped by that group's id
(never a broad ``ray stop``, which would hit other clusters on the machine).
The run is the smoke recipe cut to one step per stage and two eval samples.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHORTER = ["sft.steps=1", "grpo.steps=1", "eval.num_samples=2", "checkpoint.every_n_steps=1"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_cli() -> str:
    """The ``ray`` CLI beside this interpreter, else the one on PATH (a virtual
    environment that reuses the system's site-packages has none of its own)."""
    beside = Path(sys.executable).with_name("ray")
    return str(beside) if beside.exists() else shutil.which("ray") or str(beside)


def _wait_for_dashboard(url: str, head: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if head.poll() is not None:
            raise RuntimeError(f"ray start exited with {head.returncode}")
        try:
            with urllib.request.urlopen(f"{url}/api/version", timeout=2):
                return
        except OSError:
            time.sleep(1.0)
    raise TimeoutError(f"no Ray dashboard at {url} after {timeout_s} s")


@pytest.fixture
def head():
    """A Ray head on 127.0.0.1; yields the job-submission address."""
    env = {
        **os.environ,
        "RAY_AUTH_MODE": "disabled",
        "WANDB_MODE": "offline",
        "OMP_NUM_THREADS": "1",
    }
    port, dash = _free_port(), _free_port()
    temp = tempfile.mkdtemp(prefix="r2ray")  # short: Ray's socket paths have a length limit
    cmd = [
        _ray_cli(), "start", "--head", "--block", f"--port={port}", "--node-ip-address=127.0.0.1",
        "--include-dashboard=true", "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}",
        f"--temp-dir={temp}", "--disable-usage-stats",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT
    )
    url = f"http://127.0.0.1:{dash}"
    try:
        _wait_for_dashboard(url, proc)
        yield url, env
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:  # ray start --block may outlive SIGTERM: it is ours
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_ray_job_submit_runs_the_smoke_recipe_to_its_summary(head, tmp_path):
    url, env = head
    out = tmp_path / "run"
    cmd = [
        _ray_cli(), "job", "submit", f"--address={url}", "--working-dir", str(REPO), "--",
        "python", "-m", "r2dist.launch", "recipe=smoke", "runtime=ray", f"output_dir={out}", *SHORTER,
    ]  # fmt: skip
    done = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["stages"]) == {"base", "sft", "grpo"}
    steps = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    grpo = [s for s in steps if "timing_s/sync" in s]
    assert grpo and grpo[-1]["reward/failed_chunks"] == 0
