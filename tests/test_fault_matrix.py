"""A worker SIGKILLed at each phase of a GRPO run (runtime=ray, real processes): what it costs.

The cells are ``tools/fault_matrix.py``'s, run on one private Ray cluster for the
module. The default tier runs the cells marked ``default`` there (the mid-sync
rollout kill of issue 24, a reward worker killed while scoring, a learner rank
killed in its update and resumed); the whole matrix is behind the
``fault_matrix`` marker:

    python -m pytest -m fault_matrix tests/test_fault_matrix.py

``python tools/fault_matrix.py`` runs the same cells and writes
``docs/results/fault_matrix.json``; ``test_the_recorded_matrix_is_every_cell_as_expected``
checks that file, ``tests/test_figures.py`` the table docs/ray.md renders from it.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import ray
from ray.exceptions import ActorDiedError, ActorUnavailableError, RayTaskError

from r2dist import results
from r2dist.runtime.gather import actor_died

TOOL = Path(__file__).resolve().parents[1] / "tools" / "fault_matrix.py"


def _tool():
    spec = importlib.util.spec_from_file_location("fault_matrix_tool", TOOL)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


fm = _tool()


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    fm.start_cluster(root)
    yield fm.Matrix(root)
    ray.shutdown()


def _cells():
    for cell in fm.CELLS:
        marks = () if cell.default else (pytest.mark.fault_matrix,)
        yield pytest.param(cell, id=cell.name, marks=marks)


@pytest.mark.parametrize("cell", _cells())
def test_a_killed_worker_costs_what_the_matrix_says(matrix, cell):
    result = matrix.run(cell)
    assert result["fired"], f"{cell.point} was never reached {cell.nth} times"
    assert result["steps"] == list(range(1, fm.STEPS + 1))  # every step once, in order
    assert result["outcome"] == cell.expect, result
    if cell.worker == "learner":
        assert re.match(r"LearnerGroupError: learner rank \d died \(ActorDiedError", result["error"])
        assert result["resume_error"] is None
    else:
        assert result["error"] is None, result["error"]


def test_the_recorded_matrix_is_every_cell_as_expected():
    cells = results.load(fm.RESULTS)["figures"]["cells"]
    assert [c["name"] for c in cells] == [c.name for c in fm.CELLS]  # the whole matrix
    assert all(c["fired"] and c["outcome"] == c["expect"] for c in cells)
    assert fm.figures(cells) == results.load(fm.RESULTS)["figures"]  # what main() writes


def test_a_task_that_raised_is_not_its_actors_death():
    """Ray makes a task's error an instance of its cause's type: a live learner rank whose
    call to a dead rollout actor failed raises a RayActorError too."""
    inner = RayTaskError("send_weights", "tb", ActorUnavailableError("gone", None))
    assert not actor_died(inner.as_instanceof_cause())
    assert actor_died(ActorDiedError()) and actor_died(ActorUnavailableError("gone", None))


def _reach(tmp_path: Path, point: str, times: int, spec: dict | None) -> subprocess.CompletedProcess:
    fault = tmp_path / "fault.json"
    if spec is not None:
        fault.write_text(json.dumps(spec))
    code = (
        "from r2dist import faults\n"
        "faults.arm()\n"
        f"for n in range({times}):\n"
        f"    print(n, flush=True)\n"
        f"    faults.reached({point!r})\n"
    )
    env = {**os.environ, "R2DIST_FAULT": str(fault)}
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)


def test_a_fault_kills_its_process_the_nth_time_and_only_once(tmp_path):
    killed = _reach(tmp_path, "reward.score", 5, {"point": "reward.score", "nth": 3})
    assert killed.returncode == -signal.SIGKILL and killed.stdout.split() == ["0", "1", "2"]
    assert not (tmp_path / "fault.json").exists() and (tmp_path / "fault.json.fired").exists()
    again = _reach(tmp_path, "reward.score", 5, None)  # the restarted process finds no fault
    assert again.returncode == 0 and len(again.stdout.split()) == 5
    other = _reach(tmp_path, "reward.score", 5, {"point": "learner.save", "nth": 1})
    assert other.returncode == 0 and (tmp_path / "fault.json").exists()


def test_an_engine_fault_kills_the_children_and_spares_the_process(tmp_path):
    """``"target": "engine"``: the vLLM cells kill a rollout actor's engine core, not the actor."""
    fault = tmp_path / "fault.json"
    fault.write_text(json.dumps({"point": "rollout.sample", "target": "engine"}))
    code = (
        "import subprocess, sys\n"
        "from r2dist import faults\n"
        "child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        "faults.arm()\n"
        "faults.reached('rollout.sample')\n"
        "print(child.wait(), flush=True)\n"
    )
    env = {**os.environ, "R2DIST_FAULT": str(fault)}
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == [str(-signal.SIGKILL)] and (tmp_path / "fault.json.fired").exists()
    fault.write_text(json.dumps({"point": "rollout.sample", "target": "gpu"}))
    refused = subprocess.run([sys.executable, "-c", "from r2dist import faults; faults.arm()"],
                             env=env, capture_output=True, text=True)  # fmt: skip
    assert refused.returncode == 1 and "unknown fault target 'gpu'" in refused.stderr
