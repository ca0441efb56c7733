"""A wrong name of every kind the schema has is refused at load, in one line, exit 2.

Every kind ``r2dist.names`` resolves (a function, a dataset, a model, a checkpoint, a
directory to create, an optional package) is tried wrong through the CLI's ``main`` with
``--dry-run`` (the same load a run makes), and right, where it must load; a real
launch without ``--dry-run`` stops at load too, before it writes anything and with
no traceback (the output directory's ``mkdir`` and the reward workers' import would
otherwise be where a wrong name surfaces).
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from r2dist import launch
from r2dist.names import PACKAGES

REPO = Path(__file__).resolve().parents[1]


def _file(root: Path) -> Path:
    (root / "afile").write_text("not a directory\n")
    return root / "afile"


def _empty_dir(root: Path) -> Path:
    (root / "empty").mkdir()
    return root / "empty"


def _dataset(root: Path) -> Path:
    (root / "ds").mkdir(exist_ok=True)
    (root / "ds" / "samples.jsonl").write_text("")
    return root / "ds"


def _model(root: Path) -> Path:
    (root / "model").mkdir()
    (root / "model" / "config.json").write_text("{}")
    return root / "model"


def _checkpoint(root: Path) -> Path:
    path = root / "run" / "checkpoints" / "step_4"
    path.mkdir(parents=True)
    (path / "COMPLETE").write_text("")
    (path / "trainer_state.json").write_text(
        json.dumps({"stage": "sft", "stage_step": 4, "global_step": 4})
    )
    return path


def _disk(train: str, eval_: str) -> list[str]:
    return ["data.source=disk", f"data.train_path={train}", f"data.eval_path={eval_}"]


# kind -> {case: (overrides from tmp_path, words the line must hold)}
Case = tuple[Callable[[Path], list[str]], str]
WRONG: dict[str, dict[str, Case]] = {
    "function (reward.custom)": {
        "no module": (lambda t: ["reward.custom=no_such_module:fn"], "cannot import"),
        "no function": (lambda t: ["reward.custom=os.path:no_such_fn"], "has no attribute"),
        "not callable": (lambda t: ["reward.custom=os:sep"], "is not callable"),
    },
    "dataset directory (data.train_path, data.eval_path)": {
        "missing": (lambda t: _disk(str(t / "nope"), str(_dataset(t))), "does not exist"),
        "a file": (lambda t: _disk(str(_dataset(t)), str(_file(t))), "is a file"),
        "no samples": (
            lambda t: _disk(str(_empty_dir(t)), str(_dataset(t))),
            "not a dataset directory",
        ),
    },
    "model (model.name_or_path)": {
        "missing path": (lambda t: [f"model.name_or_path={t / 'nope'}"], "does not exist"),
        "a file": (lambda t: [f"model.name_or_path={_file(t)}"], "is a file"),
        "no config.json": (
            lambda t: [f"model.name_or_path={_empty_dir(t)}"],
            "not a model directory",
        ),
        "not a hub id": (lambda t: ["model.name_or_path=Qwen 2.5 VL"], "nor a hub id"),
    },
    "checkpoint directory (resume)": {
        "missing": (lambda t: [f"resume={t / 'nope'}"], "does not exist"),
        "a file": (lambda t: [f"resume={_file(t)}"], "is a file"),
        "not a checkpoint": (lambda t: [f"resume={_empty_dir(t)}"], "not a complete checkpoint"),
    },
    "output directory (output_dir)": {
        "a file": (lambda t: [f"output_dir={_file(t)}"], "is a file"),
        "under a file": (lambda t: [f"output_dir={_file(t) / 'run'}"], "cannot create"),
    },
    "cache directory (data.cache_dir)": {
        "a file": (lambda t: [f"data.cache_dir={_file(t)}"], "is a file"),
        "under a file": (lambda t: [f"data.cache_dir={_file(t) / 'c'}"], "cannot create"),
    },
}
CASES = [(kind, case) for kind, cases in WRONG.items() for case in cases]


def _key_of(kind: str, overrides: list[str]) -> str:
    """The key the line must name: the one in the kind's brackets that is overridden
    wrong (for datasets, the one that is not the good dataset)."""
    keys = kind[kind.index("(") + 1 : -1].split(", ")
    set_keys = [o.partition("=")[0] for o in overrides if not o.endswith("/ds")]
    return next(k for k in keys if k in set_keys)


@pytest.mark.parametrize(("kind", "case"), CASES, ids=[f"{k.split()[0]}-{c}" for k, c in CASES])
def test_a_wrong_name_is_refused_at_load_in_one_line(kind, case, tmp_path, capsys) -> None:
    make, words = WRONG[kind][case]
    overrides = make(tmp_path)
    key = _key_of(kind, overrides)
    given = next(o for o in overrides if o.startswith(f"{key}="))
    rc = launch.main(["recipe=smoke", f"output_dir={tmp_path / 'out'}", *overrides, "--dry-run"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"error: key '{key}' in override '{given}': ") and words in lines[0]


def test_right_names_of_every_kind_load(tmp_path, capsys) -> None:
    overrides = [
        "reward.custom=os.path:join",
        *_disk(str(_dataset(tmp_path)), str(_dataset(tmp_path))),
        f"model.name_or_path={_model(tmp_path)}",
        f"resume={_checkpoint(tmp_path)}",
        f"output_dir={tmp_path / 'new' / 'run'}",  # made by the run: its parents too
    ]
    assert launch.main(["recipe=smoke", *overrides, "--dry-run"]) == 0
    hub = launch.main(
        ["recipe=smoke", "model.name_or_path=Qwen/Qwen2.5-VL-3B-Instruct", "--dry-run"]
    )
    cache = launch.main(["recipe=smoke", f"data.cache_dir={tmp_path / 'c' / 'd'}", "--dry-run"])
    assert (hub, cache) == (0, 0)
    assert capsys.readouterr().err == ""
    assert not (tmp_path / "new").exists() and not (tmp_path / "c").exists()


@pytest.mark.parametrize(
    "override",
    ["output_dir={file}/run", "reward.custom=no_such_module:fn", "data.cache_dir={file}/c"],
)
def test_a_real_launch_stops_at_load_before_it_writes(override: str, tmp_path: Path) -> None:
    file = _file(tmp_path)
    out = tmp_path / "out"
    args = ["recipe=smoke", f"output_dir={out}", override.format(file=file)]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.run(
        [sys.executable, "-m", "r2dist.launch", *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    key = override.partition("=")[0]
    assert proc.returncode == 2, proc.stderr
    assert (
        proc.stderr.startswith(f"error: key '{key}' in override ")
        and "Traceback" not in proc.stderr
    )
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize(("setting", "module"), list(PACKAGES.items()), ids=lambda v: str(v))
def test_a_setting_whose_package_is_missing_is_refused_under_runtime_local(
    setting, module, tmp_path, capsys
) -> None:
    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed here")
    key, value = setting
    args = ["recipe=smoke", f"output_dir={tmp_path / 'out'}", f"{key}={value}", "--dry-run"]
    assert launch.main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: key '{key}' in override ")
    assert f"needs the {module} package" in lines[0]
    # Under Ray the workers' nodes may have it: the driver does not judge.
    assert launch.main([*args, "runtime=ray"]) == 0
