"""r2dist's vLLM usage against the real vLLM 0.34 package (tools/check_vllm_api.py).

The check runs in the separate, CPU-only environment that
``tools/make_vllm_api_env.sh`` builds (``.venv-vllm-api``): vLLM cannot be
installed beside r2dist's own torch. Without that environment both tests skip.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
VENV_PYTHON = REPO / ".venv-vllm-api" / "bin" / "python"
CHECK = REPO / "tools" / "check_vllm_api.py"

pytestmark = pytest.mark.slow


def run_check(*args: str) -> tuple[int, str, dict]:
    if not VENV_PYTHON.exists():
        pytest.skip(f"no {VENV_PYTHON}: build it with tools/make_vllm_api_env.sh")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["HF_HUB_OFFLINE"] = "1"
    proc = subprocess.run(
        [str(VENV_PYTHON), str(CHECK), *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    assert lines, f"no output; stderr:\n{proc.stderr[-4000:]}"
    try:
        summary = json.loads(lines[-1])
    except json.JSONDecodeError as exc:
        raise AssertionError(
            f"last line is not the JSON summary: {lines[-1]!r}\nstderr:\n{proc.stderr[-4000:]}"
        ) from exc
    return proc.returncode, proc.stdout, summary


def test_r2dist_matches_the_real_vllm_api():
    rc, out, summary = run_check()
    failed = "\n".join(line for line in out.splitlines() if line.startswith("FAIL"))
    assert summary["failed"] == 0, f"vLLM contract failures:\n{failed}"
    assert rc == 0, out[-4000:]
    assert summary["checked"] >= 20, out[-4000:]
    assert summary["vllm_version"] == "0.34.0"


def test_the_check_fails_on_a_keyword_vllm_does_not_take():
    bogus = "r2dist_bogus_engine_kwarg"
    rc, out, summary = run_check("--extra-llm-kwarg", bogus)
    assert rc == 1, out[-4000:]
    assert summary["failed"] >= 1
    assert any(f"vllm.LLM({bogus}=)" in f for f in summary["failures"]), summary["failures"]
    assert f"FAIL vllm.LLM({bogus}=)" in out
