"""``rollout.engine_watchdog`` on plain processes (the vLLM CPU tier kills a real engine core)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import psutil

from r2dist.rollout.engine_watchdog import EXIT_CODE

WATCHER = """
import subprocess, sys, time
from r2dist.rollout.engine_watchdog import EngineWatchdog, child_pids, started_processes
before = child_pids()
doomed = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
dog = EngineWatchdog(started_processes(before))
print(other.pid, flush=True)
if sys.argv[1] == "stop":
    dog.stop()  # a deliberate shutdown: the engine's processes may now exit
doomed.kill()
time.sleep(5)  # the watchdog polls every second: it ends this process first, unless stopped
other.kill()
"""


def _watch(tmp_path: Path, mode: str) -> subprocess.CompletedProcess:
    script = tmp_path / "watch.py"
    script.write_text(WATCHER)
    return subprocess.run([sys.executable, str(script), mode], capture_output=True, text=True, timeout=60)


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_a_dead_engine_process_ends_its_owner_with_one_line_and_its_other_children(tmp_path) -> None:
    run = _watch(tmp_path, "watch")
    assert run.returncode == EXIT_CODE, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.startswith("r2dist:")]
    assert len(lines) == 1 and "died; this process" in lines[0] and "resume=auto" in lines[0]
    assert _gone(int(run.stdout.split()[0]))  # the engine's other process went with it


def test_a_stopped_watchdog_lets_the_engine_exit(tmp_path) -> None:
    run = _watch(tmp_path, "stop")
    assert run.returncode == 0, run.stderr
    assert "died; this process" not in run.stderr
