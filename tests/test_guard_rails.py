"""The reliability matrix of issue 12: every case of its "Why", as a new user or a
hostile input would meet it, gives one clear line and exit status 2 (or is
prevented, and the files that must survive do).

Real components throughout: the CLI (in-process ``launch.main`` where it stops at
load, ``python -m r2dist.launch`` subprocesses where it reaches the run), real
files and symlinks, HTTP servers on 127.0.0.1, torch's TCPStore. The end-to-end
resume cases (``resume=PATH``, ``resume=none``) are in tests/test_local_e2e.py.
"""

from __future__ import annotations

import base64
import errno
import json
import os
import pickle
import shutil
import socket
import struct
import subprocess
import sys
import threading
import zlib
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
import yaml
from cot_samples import full_response, write_dataset
from nuscenes_fixture import make_dataroot
from PIL import Image

from r2dist import launch
from r2dist.config import Config
from r2dist.data.cot.build import FAILED_FILE, RulesValidator, build_cot
from r2dist.data.cot.http_client import ChatClient, EndpointError, redact_url
from r2dist.data.cot.teacher_http import HttpTeacher, teacher_messages
from r2dist.data.io import DatasetError, load_dataset
from r2dist.data.nuscenes import NuScenesError, convert
from r2dist.data.prompts import format_waypoints
from r2dist.recipes import config_text, load_config
from r2dist.rewards.terms import TERMS
from r2dist.tracking.tracker import Tracker
from r2dist.train.checkpoint import (
    COMPLETE,
    TrainerState,
    checkpoint_dir,
    complete_checkpoints,
    mark_complete,
    prune,
    read_state,
    save_checkpoint,
)
from r2dist.train.errors import RunError
from r2dist.train.prepare import prepare_model
from r2dist.train.run_dir import LOCK_FILE, MARKER_FILE, RunFiles, RunLock
from r2dist.validate import choices

REPO = Path(__file__).resolve().parent.parent
CLUSTER = REPO / "cluster"
TOOL_TIMEOUT_S = 120


def _load_tool(name: str):
    """tools/ is not a package: load a CLI module from its file."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"{name}_tool", REPO / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


build_main = _load_tool("build_cot").main


def cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str]]:
    """``launch.main`` in this process: (exit status, stderr lines)."""
    rc = launch.main(list(args))
    return rc, capsys.readouterr().err.strip().splitlines()


def launch_proc(
    *args: str, cwd: Path = REPO, env: dict | None = None
) -> subprocess.CompletedProcess:
    """``python -m r2dist.launch ARGS`` as a user runs it."""
    full_env = {
        **os.environ,
        "WANDB_MODE": "offline",
        "HF_HUB_OFFLINE": "1",
        "OMP_NUM_THREADS": "2",
    }
    full_env["PYTHONPATH"] = os.pathsep.join([str(REPO), full_env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "r2dist.launch", *args],
        cwd=cwd,
        env={**full_env, **(env or {})},
        capture_output=True,
        text=True,
        timeout=TOOL_TIMEOUT_S,
    )


def error_lines(proc: subprocess.CompletedProcess) -> list[str]:
    """The ``error:`` lines of a run's stderr (libraries may warn above them)."""
    return [line for line in proc.stderr.splitlines() if line.startswith("error:")]


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One synthetic-data cache for every run in this module."""
    return tmp_path_factory.mktemp("data_cache")


# =============================================================================== data loss


def test_empty_output_dir_with_resume_none_leaves_the_working_directory_untouched(tmp_path: Path):
    for name in ("models", "eval", "wandb"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "keep.txt").write_text(name)
    proc = launch_proc("recipe=smoke", "output_dir=", "resume=none", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == (
        "error: key 'output_dir' in override 'output_dir=' must be a directory; "
        "got '' (an unset variable?)"
    )
    for name in ("models", "eval", "wandb"):
        assert (tmp_path / name / "keep.txt").read_text() == name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval", "models", "wandb"]


def test_keep_last_0_is_refused(capsys):
    assert cli(capsys, "recipe=smoke", "checkpoint.keep_last=0", "--dry-run") == (
        2,
        [
            "error: key 'checkpoint.keep_last' in override 'checkpoint.keep_last=0' must be >= 1 "
            "(0 would delete every checkpoint as it is written); got 0"
        ],
    )


def test_tilde_output_dir_is_the_home_directory_and_dry_run_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
):
    home, cwd = tmp_path / "home", tmp_path / "cwd"
    home.mkdir(), cwd.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(cwd)
    assert launch.main(["recipe=smoke", "output_dir=~/x", "--dry-run"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["output_dir"] == str(home / "x")
    assert list(home.iterdir()) == [] and list(cwd.iterdir()) == []  # no ./~ and no config.yaml


# ============================================================== runs that do nothing or die late

BAD_VALUES = {
    "rollout.group_size=1": "must be >= 2 (GRPO learns from how a prompt's G answers differ); got 1",
    "grpo.lr=-1": "must be > 0; got -1.0",
    "rollout.temperature=0": "must be > 0; got 0.0",
    "grpo.prompts_per_step=0": "must be >= 1; got 0",
    "grpo.micro_batch_size=0": "must be >= 1; got 0",
    "sft.micro_batch_size=0": "must be >= 1; got 0",
    "grpo.micro_batch_tokens=-1": "must be >= 0; got -1",
    "sft.micro_batch_tokens=-1": "must be >= 0; got -1",
    "learner.logprob_chunk=0": "must be >= 1; got 0",
    "checkpoint.every_n_steps=0": "must be >= 1; got 0",
    "sft.steps=0": "must be >= 1; got 0",
    "grpo.steps=0": "must be >= 1; got 0",
    "rollout.top_p=2": "must be in (0, 1]; got 2.0",
    "stages=[]": "must be a non-empty list of sft, grpo; got []",
    "stages=[sft,sft]": "must be a list without repeats; got ['sft', 'sft']",
    "eval.protocols=[]": "must be a non-empty list of L2 protocols; got []",
    "stages=[grpo,sft]": "must be in the order sft, grpo (GRPO starts from the SFT model); "
    "got ['grpo', 'sft']",
    # check_algorithm_config, now called at load
    "algorithm.clip_eps_low=1.5": ": algorithm.clip_eps_low must be in [0, 1), got 1.5",
    "reward.weights.pos=-1": ": reward.weights.pos=-1.0; expected a finite number >= 0",
}


@pytest.mark.parametrize("override", BAD_VALUES)
def test_a_value_that_would_train_nothing_or_die_late_fails_at_load(override: str, capsys):
    key = override.partition("=")[0]
    rest = BAD_VALUES[override]
    sep = "" if rest.startswith(":") else " "
    expected = f"error: key '{key}' in override '{override}'{sep}{rest}"
    assert cli(capsys, "recipe=smoke", override, "--dry-run") == (2, [expected])


def test_a_reward_with_every_term_off_is_refused(capsys):
    off = [f"reward.weights.{t}=0" for t in TERMS] + [
        "reward.use_format=false"
    ]
    rc, lines = cli(capsys, "recipe=smoke", *off, "--dry-run")
    assert rc == 2 and len(lines) == 1
    assert lines[0].startswith(
        "error: key 'reward.use_format' in override 'reward.use_format=false'"
    )
    assert "GRPO trains nothing" in lines[0]


def test_choices_come_from_the_registries(monkeypatch: pytest.MonkeyPatch):
    from r2dist.algo import AGG_MODES, KL_ESTIMATORS, STD_MODES, kl
    from r2dist.driving.metrics import PROTOCOLS
    from r2dist.rewards.physics import TRANSFORMS

    table = choices()
    assert table["algorithm.kl_estimator"] == tuple(KL_ESTIMATORS)
    assert table["algorithm.advantage_std"] == tuple(STD_MODES)
    assert table["algorithm.loss_agg"] == tuple(AGG_MODES)
    assert table["eval.protocols"] == PROTOCOLS and table["reward.transform"] == TRANSFORMS
    # A newly registered estimator is a valid recipe value with no table to edit.
    monkeypatch.setitem(kl.KL_ESTIMATORS, "k9", kl.KL_ESTIMATORS["k3"])
    choices.cache_clear()
    try:
        assert load_config("smoke", ["algorithm.kl_estimator=k9"]).algorithm.kl_estimator == "k9"
    finally:
        choices.cache_clear()


ALREADY_CLEAR = {
    "unknown key": (
        ["algorithm.kl_coeff=1"],
        "error: unknown key 'algorithm.kl_coeff' in override 'algorithm.kl_coeff=1'; "
        "did you mean 'algorithm.kl_coef'?",
    ),
    "wrong type": (
        ["grpo.steps=abc"],
        "error: key 'grpo.steps' in override 'grpo.steps=abc' expects int, got 'abc'",
    ),
    "unknown choice": (
        ["rollout.engine=sglang"],
        "error: key 'rollout.engine' in override 'rollout.engine=sglang' must be one of 'hf', "
        "'vllm'; got 'sglang'",
    ),
}


@pytest.mark.parametrize("case", ALREADY_CLEAR)
def test_mistakes_that_were_already_one_line_still_are(case: str, capsys):
    overrides, expected = ALREADY_CLEAR[case]
    assert cli(capsys, "recipe=smoke", *overrides, "--dry-run") == (2, [expected])


def test_broken_yaml_and_extends_loops_are_one_line(tmp_path: Path, capsys):
    broken = tmp_path / "broken.yaml"
    broken.write_text("seed: 1\ngrpo:\n  steps: [1\n")
    rc, lines = cli(capsys, f"recipe={broken}", "--dry-run")
    assert (
        rc == 2 and len(lines) == 1 and lines[0].startswith(f"error: malformed YAML in {broken}:")
    )
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    rc, lines = cli(capsys, f"recipe={tmp_path / 'a.yaml'}", "--dry-run")
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("error: recipe cycle: ")


# =============================================================================== file leaks


class Endpoint:
    """A chat-completions endpoint on 127.0.0.1 that records every request it gets.

    ``answer(handler, body)`` writes the response; the default replies with the
    sample's template chain, found by the true answer in the prompt.
    """

    def __init__(self, answer: Callable | None = None, samples=()) -> None:
        self.requests: list[dict] = []
        self.samples = list(samples)
        self.answer = answer or self.reply
        endpoint = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                endpoint.requests.append(
                    {"path": self.path, "authorization": self.headers.get("Authorization")}
                )
                endpoint.answer(self, body)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.base = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def reply(self, handler: BaseHTTPRequestHandler, body: bytes) -> None:
        text = "".join(p.get("text", "") for p in json.loads(body)["messages"][-1]["content"])
        (sample,) = [s for s in self.samples if format_waypoints(s.future, 2) in text]
        send(
            handler, 200, json.dumps({"choices": [{"message": {"content": full_response(sample)}}]})
        )

    def __enter__(self) -> Endpoint:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def send(
    handler: BaseHTTPRequestHandler, status: int, text: str, headers: dict | None = None
) -> None:
    data = text.encode()
    handler.send_response(status)
    for key, value in {"Content-Type": "application/json", **(headers or {})}.items():
        handler.send_header(key, value)
    handler.send_header("Content-Length", str(len(data)))
    handler.end_headers()
    handler.wfile.write(data)


def _rows(root: Path) -> list[dict]:
    return [json.loads(line) for line in (root / "samples.jsonl").read_text().splitlines()]


def _set_image(root: Path, index: int, image: str) -> None:
    rows = _rows(root)
    rows[index]["image"] = image
    (root / "samples.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


@pytest.mark.parametrize(
    "image,reason",
    [
        (
            "../../../../etc/passwd",
            "'../../../../etc/passwd' is a path with '..'; expected a path below the root",
        ),
        (
            "/etc/passwd",
            "'/etc/passwd' is an absolute path (or one with backslashes); expected a path relative to the root",
        ),
    ],
    ids=["dotdot", "absolute"],
)
def test_an_image_path_out_of_the_dataset_is_never_read_copied_or_sent(
    tmp_path: Path, capsys, image: str, reason: str
):
    root = write_dataset(tmp_path / "in", 2)
    _set_image(root, 1, image)
    with Endpoint() as teacher:
        args = [
            "--in",
            str(root),
            "--out",
            str(tmp_path / "out"),
            "--teacher",
            teacher.base + "/v1",
        ]
        assert build_main([*args, "--no-progress"]) == 2
    assert teacher.requests == []
    assert capsys.readouterr().err.strip() == (
        f"build_cot: {root / 'samples.jsonl'}:2: field 'image': {reason}"
    )
    assert not (tmp_path / "out").exists()


def test_a_symlink_out_of_the_images_directory_is_refused(tmp_path: Path, capsys):
    root = write_dataset(tmp_path / "in", 2)
    outside = tmp_path / "secret.png"
    Image.new("RGB", (8, 6)).save(outside)
    (root / "images" / "s1.png").unlink()
    (root / "images" / "s1.png").symlink_to(outside)
    assert build_main(["--in", str(root), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        f"build_cot: {root / 'samples.jsonl'}:2: field 'image': 'images/s1.png' leads out of"
    )
    assert "\n" not in err
    assert not (tmp_path / "out").exists()
    # A link that stays inside the dataset is a plain file to the loader.
    (root / "images" / "s1.png").unlink()
    (root / "images" / "s1.png").symlink_to(root / "images" / "s0.png")
    assert len(load_dataset(root)) == 2


def test_the_nuscenes_converter_refuses_a_camera_file_out_of_the_dataroot(tmp_path: Path):
    root = tmp_path / "nusc"
    make_dataroot(root)
    table = root / "v1.0-mini" / "sample_data.json"
    rows = json.loads(table.read_text())
    cams = {r["token"] for r in rows if r["filename"].startswith("samples/CAM_FRONT/")}
    for row in rows:
        if row["token"] in cams:
            row["filename"] = "samples/../../../etc/hostname"
    table.write_text(json.dumps(rows))
    with pytest.raises(NuScenesError) as info:
        convert(root, "v1.0-mini", "train", tmp_path / "out")
    token, _, rest = str(info.value).removeprefix("sample_data ").partition(": ")
    assert token in cams and rest == (
        "filename 'samples/../../../etc/hostname' is a path with '..'; expected a path below the root"
    )
    assert not list((tmp_path / "out").rglob("*.jpg"))


def test_a_redirect_to_another_origin_never_gets_the_key_or_the_data(tmp_path: Path, monkeypatch):
    root = write_dataset(tmp_path / "in", 2)
    samples = load_dataset(root).samples
    monkeypatch.setenv("COT_KEY", "sk-test-0123456789")
    with Endpoint(lambda h, b: send(h, 500, "should never be asked")) as elsewhere:

        def redirect(handler, body):
            send(handler, 307, "", {"Location": elsewhere.base + "/v1/chat/completions"})

        with Endpoint(redirect) as origin:
            args = [
                "--in",
                str(root),
                "--out",
                str(tmp_path / "out"),
                "--teacher",
                origin.base + "/v1",
            ]
            args += ["--api-key-env", "COT_KEY", "--retries", "0", "--no-progress"]
            assert build_main(args) == 1
            client = ChatClient.from_env(
                origin.base + "/v1", "m", "COT_KEY", retries=2, backoff=0.01
            )
            image = (root / samples[0].image).read_bytes()
            with pytest.raises(EndpointError) as info:
                client.complete(teacher_messages(samples[0], image, "image/png"))
    assert elsewhere.requests == []  # not the key, not the image: nothing at all
    assert {r["authorization"] for r in origin.requests} == {"Bearer sk-test-0123456789"}
    assert len(origin.requests) == 3  # the refusal is final: not retried
    assert str(info.value) == (
        f"{origin.base}/v1/chat/completions redirected to another origin, "
        f"{elsewhere.base}/v1/chat/completions; not followed, so neither the key nor the data "
        "leave the endpoint's origin (give the final URL instead)"
    )
    failed = [
        json.loads(line) for line in (tmp_path / "out" / FAILED_FILE).read_text().splitlines()
    ]
    assert sorted(f["id"] for f in failed) == ["s0", "s1"]
    assert all("redirected to another origin" in f["reason"] for f in failed)


def test_a_redirect_within_the_origin_is_followed_with_the_key(tmp_path: Path):
    root = write_dataset(tmp_path / "in", 2)
    samples = load_dataset(root).samples
    with Endpoint(samples=samples) as server:
        plain = server.answer

        def moved(handler, body):
            if handler.path.startswith("/old/"):
                send(handler, 308, "", {"Location": "/v1/chat/completions"})
            else:
                plain(handler, body)

        server.answer = moved
        client = ChatClient(server.base + "/old", "m", api_key="sk-same-origin", backoff=0.01)
        result = build_cot(
            root, tmp_path / "out", HttpTeacher(client), RulesValidator(), progress=False
        )
    assert result.kept == 2
    assert [r["path"] for r in server.requests[:2]] == [
        "/old/chat/completions",
        "/v1/chat/completions",
    ]
    assert {r["authorization"] for r in server.requests} == {"Bearer sk-same-origin"}


def test_credentials_and_query_strings_never_reach_failed_jsonl_or_the_console(
    tmp_path: Path, monkeypatch, capsys
):
    root = write_dataset(tmp_path / "in", 1)
    monkeypatch.setenv("COT_KEY", "sk-key-secret-42")

    def echo(handler, body):  # a server that quotes every secret back, as some do in errors
        send(handler, 401, f"bad key {handler.headers.get('Authorization')} for {handler.path}")

    with Endpoint(echo) as server:
        host = server.base.removeprefix("http://")
        url = f"http://alice:pw-secret-77@{host}/v1?api-key=query-secret-99"
        args = ["--in", str(root), "--out", str(tmp_path / "out"), "--teacher", url]
        assert build_main([*args, "--api-key-env", "COT_KEY", "--no-progress"]) == 1
    written = (tmp_path / "out" / FAILED_FILE).read_text()
    console = capsys.readouterr()
    basic = base64.b64encode(b"alice:pw-secret-77").decode()  # what the URL's user info becomes
    for secret in ("sk-key-secret-42", "pw-secret-77", "query-secret-99", "alice", basic):
        assert secret not in written and secret not in console.out + console.err
    (row,) = [json.loads(line) for line in written.splitlines()]
    assert row["reason"].startswith(
        f"HTTP 401 from http://***@{host}/v1/chat/completions?***: bad key"
    )
    assert redact_url("https://u:p@h:1/v1?k=v#f") == "https://***@h:1/v1?***"


# ======================================================================== code execution


class _Pwn:
    """A pickle that runs a shell command when loaded."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.slow
def test_a_malicious_optimizer_pickle_does_not_run_on_resume_path(cache: Path, tmp_path: Path):
    first, second, marker = tmp_path / "first", tmp_path / "second", tmp_path / "pwned"
    common = [
        "recipe=smoke",
        f"data.cache_dir={cache}",
        "stages=[sft]",
        "eval.enabled=false",
        "learner.backend=torch",
        "logging.wandb=false",
        "logging.progress=false",
    ]
    assert launch_proc(*common, "sft.steps=1", f"output_dir={first}").returncode == 0
    ckpt = first / "checkpoints" / "step_1"
    with (ckpt / "optimizer.pt").open("wb") as fh:
        pickle.dump({"optimizer": _Pwn(marker), "scheduler": {}}, fh, protocol=2)
    proc = launch_proc(*common, "sft.steps=2", f"output_dir={second}", f"resume={ckpt}")
    assert proc.returncode == 2, proc.stderr
    assert not marker.exists()
    assert error_lines(proc) == [
        f"error: checkpoint {ckpt}: its optimizer state holds more than tensors (Trying to load "
        "unsupported GLOBAL posix.system whose module posix is blocked); r2dist loads saved "
        "state with weights_only=True and runs no code from a file"
    ]


def test_the_readme_says_what_must_be_trusted_like_code():
    text = " ".join((REPO / "README.md").read_text().split())
    assert "resume only from a DeepSpeed checkpoint you would run as code" in text
    assert "a recipe must be trusted like code" in text and "reward.custom" in text


# ============================================================================== exposure


def test_the_cluster_dashboards_bind_loopback_or_demand_a_token():
    ray_up = yaml.safe_load((CLUSTER / "ray_up.yaml").read_text())
    assert ray_up["auth_mode"] == "token"
    (start,) = [c for c in ray_up["head_start_ray_commands"] if c.startswith("ray start")]
    assert "--dashboard-host=127.0.0.1" in start
    spec = yaml.safe_load((CLUSTER / "kuberay.yaml").read_text())["spec"]
    pods = [spec["headGroupSpec"], *spec["workerGroupSpecs"]]
    for pod in pods:
        env = {e["name"]: e for e in pod["template"]["spec"]["containers"][0]["env"]}
        assert env["RAY_AUTH_MODE"]["value"] == "token"
        assert env["RAY_AUTH_TOKEN"]["valueFrom"]["secretKeyRef"]["name"] == "r2dist-ray-token"


def _listeners(port: int) -> set[str]:
    """Local addresses of the sockets LISTENing on ``port`` (from /proc/net/tcp*)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, _, state = line.split()[1:4]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:
                found.add(address)
    return found


def test_the_local_process_group_listens_on_loopback_only():
    script = (
        "import os, time\n"
        "from r2dist.workers.train_engine import ensure_single_process_group\n"
        "os.environ['MASTER_PORT'] = '1'  # an inherited value is not used\n"
        "ensure_single_process_group()\n"
        "print(os.environ['MASTER_PORT'], flush=True)\n"
        "time.sleep(30)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        port = int(proc.stdout.readline())
        assert _listeners(port) == {"0100007F"}  # 127.0.0.1, and nothing on 0.0.0.0 or ::
    finally:
        proc.kill()
        proc.wait()


def test_free_endpoint_holds_its_port_until_the_store_takes_it():
    import datetime

    import torch.distributed as dist

    from r2dist.sync.broadcast import free_endpoint

    host, port = free_endpoint("127.0.0.1")
    with socket.socket() as other, pytest.raises(OSError) as info:
        other.bind((host, port))  # any other process binding it meanwhile fails
    assert info.value.errno == errno.EADDRINUSE
    store = dist.TCPStore(host, port, 1, True, timeout=datetime.timedelta(seconds=10))
    store.set("k", "v")
    assert store.get("k") == b"v"


# ================================================================= checkpoints that cannot lie


def _checkpoint(out: Path, step: int, stage: str = "sft") -> Path:
    path = checkpoint_dir(out, step)
    (path / "model.safetensors").write_bytes(b"weights")
    mark_complete(path, TrainerState(stage, step, step))
    return path


def test_saving_into_an_existing_checkpoint_removes_complete_first(tmp_path: Path):
    old = _checkpoint(tmp_path, 6)
    (old / "stale.bin").write_bytes(b"from the attempt before the resume")
    again = checkpoint_dir(tmp_path, 6)  # a new save begins here; a kill now...
    (again / "model.safetensors").write_bytes(b"half")
    assert complete_checkpoints(tmp_path) == []  # ...leaves no torn directory marked complete
    assert not (again / "stale.bin").exists()
    mark_complete(again, TrainerState("sft", 6, 6))
    assert complete_checkpoints(tmp_path) == [again] and read_state(again).stage_step == 6


def test_only_strict_step_names_are_checkpoints(tmp_path: Path):
    keep = [_checkpoint(tmp_path, n) for n in (1, 2, 10)]
    for name in ("step_1.bak", "step_1_copy", "step_01", "step_-3", "step_x"):
        shutil.copytree(keep[0], tmp_path / "checkpoints" / name)
    assert complete_checkpoints(tmp_path) == keep
    prune(tmp_path, keep_last=1)
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "step_-3",
        "step_01",
        "step_1.bak",
        "step_10",
        "step_1_copy",
        "step_x",
    ]
    with pytest.raises(FileNotFoundError, match="is not a complete checkpoint"):
        read_state(tmp_path / "checkpoints" / "step_1_copy")


def test_both_stages_save_through_the_one_checkpoint_writer(tmp_path: Path):
    from r2dist.train import grpo, sft

    assert sft.save_checkpoint is grpo.save_checkpoint is save_checkpoint

    class Learner:
        def save(self, path: Path) -> None:
            (path / "model.safetensors").write_bytes(b"weights")

    def inflight(path: Path) -> None:
        (path / "inflight.json").write_text("[]")

    for step in (2, 4, 6):
        last = save_checkpoint(tmp_path, 2, Learner(), TrainerState("grpo", step, step), inflight)
    assert complete_checkpoints(tmp_path) == [tmp_path / "checkpoints" / f"step_{n}" for n in (4, 6)]
    assert read_state(last) == TrainerState("grpo", 6, 6) and (last / "inflight.json").is_file()


def test_a_second_run_in_the_same_output_directory_is_refused(cache: Path, tmp_path: Path):
    out = tmp_path / "run"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; from r2dist.train.run_dir import RunLock\n"
            f"with RunLock(Path({str(out)!r})):\n    print('held', flush=True); time.sleep(60)\n",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        proc = launch_proc("recipe=smoke", f"output_dir={out}", f"data.cache_dir={cache}")
    finally:
        holder.kill()
        holder.wait()
    assert proc.returncode == 2
    assert error_lines(proc) == [
        f"error: output_dir {out} is in use by another run (pid {holder.pid} on "
        f"{socket.gethostname()}, lock {out / LOCK_FILE}): wait for it to end or choose another "
        "output_dir"
    ]
    assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE]  # the second run wrote nothing


def test_a_stale_lock_from_a_dead_run_is_taken_over_with_a_note(tmp_path: Path, capsys):
    (tmp_path / LOCK_FILE).write_text("pid 424242 on deadhost\n")
    with RunLock(tmp_path):
        assert (
            tmp_path / LOCK_FILE
        ).read_text() == f"pid {os.getpid()} on {socket.gethostname()}\n"
    assert capsys.readouterr().err.strip() == (
        f"note: taking over {tmp_path / LOCK_FILE}, left by a run that no longer runs "
        "(pid 424242 on deadhost)"
    )
    assert not (tmp_path / LOCK_FILE).exists()


def test_metrics_jsonl_is_repaired_and_never_holds_a_step_twice(tmp_path: Path):
    cfg = Config()
    cfg.logging.wandb = False
    with Tracker(cfg.logging, tmp_path) as tracker:
        for step in (1, 2, 3, 4):
            tracker.log({"loss": float(step)}, step)
    with (tmp_path / "metrics.jsonl").open("a") as fh:
        fh.write('{"step": 5, "loss": 5')  # a kill mid-line
    with Tracker(cfg.logging, tmp_path, keep_through=2) as resumed:  # resumed from the step-2 checkpoint
        resumed.log({"eval/l2": 0.5}, 2)  # an evaluation at the checkpoint's step merges in
        resumed.log({"loss": 30.0}, 3)
    lines = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [(r["step"], r.get("loss"), r.get("eval/l2")) for r in lines] == [
        (1, 1.0, None),
        (2, 2.0, 0.5),
        (3, 30.0, None),
    ]


def test_a_killed_init_model_build_leaves_nothing_a_later_run_trips_over(tmp_path: Path):
    from r2dist.data.synthetic import generate_dataset

    cfg = load_config("smoke", [f"output_dir={tmp_path / 'run'}"])
    train = generate_dataset(tmp_path / "train", 4, 0, image_size=56)  # its directory
    models = tmp_path / "run" / "models"
    (models / "init").mkdir(parents=True)
    (models / "init" / "tokenizer.json").write_text('{"torn": ')  # a build killed before the rename
    (models / ".init.tmp999").mkdir()
    built = prepare_model(cfg, {"train": train}, tmp_path / "run")
    assert built == models / "init" and (built / "config.json").is_file()
    json.loads((built / "tokenizer.json").read_text())
    assert sorted(p.name for p in models.iterdir()) == ["init"]


# ==================================================================== resume=none and its limits


def _recorded_run(out: Path) -> None:
    """An output directory with a marker, as a run leaves it."""
    out.mkdir(parents=True)
    RunFiles(out).claim()
    for name in ("checkpoints", "models", "eval"):
        (out / name).mkdir()
        (out / name / "f").write_text(name)
    (out / "metrics.jsonl").write_text("{}\n")


def test_resume_none_deletes_only_what_runs_recorded(tmp_path: Path):
    out = tmp_path / "run"
    _recorded_run(out)
    (out / "notes.txt").write_text("mine")
    (out / "data").mkdir()
    RunFiles(out).clear()
    assert sorted(p.name for p in out.iterdir()) == [MARKER_FILE, "data", "notes.txt"]


def test_resume_none_leaves_an_entry_no_run_recorded_and_stops(tmp_path: Path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "models").mkdir()  # there before any run recorded here (or put by hand)
    (out / "models" / "mine.bin").write_bytes(b"x")
    RunFiles(out).claim()
    (out / "eval").mkdir()
    with pytest.raises(RunError) as info:
        RunFiles(out).clear()
    assert str(info.value) == (
        f"resume=none deletes only what runs in {out} wrote, and no run recorded writing "
        f"{out / 'models'} (in {MARKER_FILE}): move it away or choose another output_dir"
    )
    assert (out / "models" / "mine.bin").exists() and (out / "eval").exists()  # nothing deleted


def test_resume_none_never_deletes_through_a_symlink(tmp_path: Path):
    out, elsewhere = tmp_path / "run", tmp_path / "elsewhere"
    _recorded_run(out)
    elsewhere.mkdir()
    (elsewhere / "precious.bin").write_bytes(b"x")
    shutil.rmtree(out / "models")
    (out / "models").symlink_to(elsewhere)
    with pytest.raises(RunError, match="does not delete through symbolic links"):
        RunFiles(out).clear()
    assert (elsewhere / "precious.bin").exists() and (out / "models").is_symlink()
    assert (out / "checkpoints" / "f").exists()


def test_resume_none_never_deletes_the_working_directory(tmp_path: Path, monkeypatch):
    out = tmp_path / "run"
    _recorded_run(out)
    monkeypatch.chdir(out / "eval")
    with pytest.raises(RunError, match="it holds the working directory"):
        RunFiles(out).clear()
    assert (out / "eval" / "f").exists()


def test_resume_none_stops_when_a_deletion_fails(cache: Path, tmp_path: Path):
    out = tmp_path / "run"
    _recorded_run(out)
    stuck = out / "checkpoints" / "f"
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(stuck)]).returncode == 0:
        undo, why = ["chattr", "-i", str(stuck)], os.strerror(errno.EPERM)
    elif os.geteuid() != 0:
        (out / "checkpoints").chmod(0o555)
        undo, why = ["chmod", "755", str(out / "checkpoints")], os.strerror(errno.EACCES)
    else:
        pytest.skip("no way to make a deletion fail here (root without chattr)")
    try:
        proc = launch_proc(
            "recipe=smoke",
            f"output_dir={out}",
            "resume=none",
            f"data.cache_dir={cache}",
            "logging.wandb=false",
        )
    finally:
        subprocess.run(undo, check=True)
    assert proc.returncode == 2, proc.stderr
    assert error_lines(proc) == [
        f"error: resume=none could not delete {out / 'checkpoints'} ({why}); stopping rather "
        "than continue the old run"
    ]
    assert not (out / "config.yaml").exists() and stuck.exists()


# ========================================================================= resume means what it says


def _foreign_grpo_checkpoint(tmp_path: Path, with_reference: bool) -> Path:
    """Another run's directory holding a complete GRPO checkpoint at step 3."""
    run = tmp_path / "their_run"
    ckpt = run / "checkpoints" / "step_3"
    ckpt.mkdir(parents=True)
    (ckpt / "trainer_state.json").write_text(
        json.dumps({"stage": "grpo", "stage_step": 1, "global_step": 3})
    )
    (ckpt / COMPLETE).write_text("ok\n")
    (run / "config.yaml").write_text(config_text(load_config("smoke", [f"output_dir={run}"])))
    if with_reference:
        (run / "models" / "sft").mkdir(parents=True)
    return ckpt


def test_resume_path_stops_when_its_kl_reference_is_gone(cache: Path, tmp_path: Path):
    ckpt = _foreign_grpo_checkpoint(tmp_path, with_reference=False)
    out = tmp_path / "mine"
    proc = launch_proc(
        "recipe=smoke", f"output_dir={out}", f"resume={ckpt}", f"data.cache_dir={cache}"
    )
    assert proc.returncode == 2, proc.stderr
    assert error_lines(proc) == [
        f"error: resume={ckpt}: its run's KL reference {tmp_path / 'their_run' / 'models' / 'sft'} "
        "is missing; GRPO cannot continue against another reference"
    ]
    assert not out.exists()  # nothing was written


@pytest.mark.parametrize(
    "case",
    ["not a checkpoint", "stage not trained", "into another run"],
)
def test_resume_path_that_cannot_be_honoured_is_one_line(
    cache: Path, tmp_path: Path, capsys, case: str
):
    ckpt = _foreign_grpo_checkpoint(tmp_path, with_reference=True)
    out = tmp_path / "mine"
    args = ["recipe=smoke", f"output_dir={out}", f"data.cache_dir={cache}"]
    if case == "not a checkpoint":
        (ckpt / COMPLETE).unlink()
        expected = (  # refused at load (r2dist.names), before the run plans its start
            f"error: key 'resume' in override 'resume={ckpt}': {ckpt} is not a complete "
            f"checkpoint (a step_<N> directory with a {COMPLETE} file); expected 'auto', 'none' "
            "or a checkpoint directory"
        )
    elif case == "stage not trained":
        args.append("stages=[sft]")
        expected = f"error: resume={ckpt}: a checkpoint of stage 'grpo', which stages=['sft'] does not train"
    else:
        out.mkdir()
        (out / "run_state.json").write_text(json.dumps({"done": ["eval_base"], "evals": {}}))
        expected = (
            f"error: resume={ckpt}: output_dir {out} already holds a run; continuing another "
            "run's checkpoint needs a fresh output_dir"
        )
    assert cli(capsys, *args, f"resume={ckpt}") == (2, [expected])


def test_a_missing_start_model_and_kl_reference_is_one_line_before_any_work(
    cache: Path, tmp_path: Path, capsys
):
    missing = tmp_path / "outputs" / "sft_7b" / "models" / "sft"  # sft_7b was never run
    out = tmp_path / "grpo"
    given = f"model.name_or_path={missing}"
    rc, lines = cli(capsys, "recipe=grpo_7b", f"output_dir={out}", given)
    assert (rc, lines) == (
        2,
        [
            f"error: key 'model.name_or_path' in override '{given}': {missing} does not exist "
            "(the start model: train or download it first); expected 'tiny', a model directory "
            "or a hub id"
        ],
    )
    assert not out.exists()


def test_dry_run_does_not_touch_a_real_run(tmp_path: Path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.yaml").write_text("# the real run's config\n")
    assert launch.main(["recipe=smoke", f"output_dir={out}", "grpo.steps=9", "--dry-run"]) == 0
    assert "steps: 9" in capsys.readouterr().out
    assert (out / "config.yaml").read_text() == "# the real run's config\n"
    assert sorted(p.name for p in out.iterdir()) == ["config.yaml"]


# ============================================================================ late image errors


def _png_header_only(width: int, height: int) -> bytes:
    """A valid PNG signature and header claiming ``width x height``, with a tiny body."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + chunk(b"IEND", b"")
    )


@pytest.mark.parametrize(
    "damage,reason",
    [
        (
            lambda p: p.write_bytes(p.read_bytes()[:-12]),
            "not a readable PNG or JPEG image (truncated PNG file)",
        ),
        (
            lambda p: p.write_bytes(b"<html>not an image</html>"),
            "not a readable PNG or JPEG image (cannot identify image file",
        ),
        (
            lambda p: p.write_bytes(_png_header_only(15_000, 15_000)),
            "over the limit of 16777216 pixels (a decompression bomb?)",
        ),
        (
            lambda p: p.write_bytes(_png_header_only(5_000, 5_000)),
            "5000 x 5000 pixels, over the limit of 16777216",
        ),
    ],
    ids=["truncated", "not-an-image", "225-megapixel-bomb", "25-megapixels"],
)
def test_a_bad_image_fails_at_load_with_its_row(tmp_path: Path, capsys, damage, reason: str):
    root = write_dataset(tmp_path / "in", 3)
    image = root / "images" / "s2.png"
    damage(image)
    with pytest.raises(DatasetError) as info:
        load_dataset(root)
    assert str(info.value).startswith(
        f"{root / 'samples.jsonl'}:3: field 'image': {image}: {reason}"
    )
    assert build_main(["--in", str(root), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("build_cot: ") and "\n" not in err and ":3: field 'image'" in err


def test_a_coordinate_beyond_a_physical_bound_is_refused_with_its_row(tmp_path: Path):
    root = write_dataset(tmp_path / "in", 2)
    rows = _rows(root)
    rows[1]["future"][5] = [411203.7, 1180.2]  # a global map coordinate, not the ego frame
    (root / "samples.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(DatasetError) as info:
        load_dataset(root)
    assert str(info.value) == (
        f"{root / 'samples.jsonl'}:2: field 'future[5][0]': expected |value| <= 1000 m "
        "(a physical bound), got 411203.7"
    )
