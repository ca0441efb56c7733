"""The CoT builder against a real chat-completions server, and its CLI.

The server runs on 127.0.0.1 in a thread of this process and misbehaves on
purpose: HTTP 500s, sleeps past the client timeout, wrong numbers, judge scores.
"""

from __future__ import annotations

import base64
import importlib.util
import json
import re
import threading
from collections import Counter
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from cot_samples import full_response, write_dataset

from r2dist.data.cot.build import (
    FAILED_FILE,
    REJECTED_FILE,
    RulesValidator,
    TemplateTeacher,
    build_cot,
)
from r2dist.data.cot.http_client import ChatClient, EndpointError
from r2dist.data.cot.judge_http import HttpJudge
from r2dist.data.cot.teacher_http import HttpTeacher, teacher_messages
from r2dist.data.cot.template import template_cot
from r2dist.data.io import iter_jsonl, load_dataset
from r2dist.data.prompts import format_response, format_waypoints
from r2dist.data.schema import Sample

FAST = {"timeout": 0.3, "backoff": 0.01}


def _load_tool():
    """tools/ is not a package: load the CLI module from its file."""
    path = Path(__file__).resolve().parents[1] / "tools" / "build_cot.py"
    spec = importlib.util.spec_from_file_location("build_cot_tool", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


build_main = _load_tool().main


# ----------------------------------------------------------------------------- HTTP server


Behaviour = Callable[[str, int], tuple[str, object]]


class ChatServer:
    """A chat-completions endpoint that finds the sample by the answer in the prompt."""

    def __init__(self, samples: list[Sample], behaviour: Behaviour, reply: Callable) -> None:
        self.samples, self.behaviour, self.reply = samples, behaviour, reply
        self.calls: Counter[str] = Counter()
        self.requests: list[dict] = []
        self.lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # quiet
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                body["authorization"] = self.headers.get("Authorization")
                s = server.find(body)
                with server.lock:
                    server.calls[s.id] += 1
                    server.requests.append(body)
                    attempt = server.calls[s.id]
                action, arg = server.behaviour(s.id, attempt)
                if action == "sleep":
                    threading.Event().wait(arg)
                if action == "status":
                    self.send_error(arg)
                    return
                content = server.reply(s, body)
                message = {"role": "assistant", "content": content}
                data = json.dumps({"choices": [{"index": 0, "message": message}]})
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data.encode())

        class Server(ThreadingHTTPServer):
            daemon_threads = True

            def handle_error(self, request, client_address):  # a client that gave up
                pass

        self.httpd = Server(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def find(self, body: dict) -> Sample:
        parts = body["messages"][-1]["content"]
        text = "".join(p.get("text", "") for p in parts)
        image = next(p["image_url"]["url"] for p in parts if p["type"] == "image_url")
        assert image.startswith("data:image/png;base64,")
        assert base64.b64decode(image.split(",", 1)[1]).startswith(b"\x89PNG")
        (s,) = [s for s in self.samples if format_waypoints(s.future, 2) in text]
        return s

    def __enter__(self) -> ChatServer:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def ok_always(sid: str, attempt: int) -> tuple[str, object]:
    return "ok", None


def template_reply(s: Sample, body: dict) -> str:
    return full_response(s)


@pytest.fixture
def data(tmp_path: Path) -> tuple[Path, list[Sample]]:
    root = write_dataset(tmp_path / "in", 4)
    return root, load_dataset(root).samples


def teacher(url: str, retries: int = 2, **kw) -> HttpTeacher:
    return HttpTeacher(ChatClient(url, "teacher-model", retries=retries, **FAST, **kw))


def test_http_teacher_good_endpoint(data, tmp_path, monkeypatch):
    root, samples = data
    monkeypatch.setenv("COT_TEST_KEY", "secret")
    with ChatServer(samples, ok_always, template_reply) as srv:
        client = ChatClient.from_env(srv.url, "teacher-model", "COT_TEST_KEY", **FAST)
        result = build_cot(
            root, tmp_path / "out", HttpTeacher(client), RulesValidator(), workers=3, progress=False
        )
    assert (result.kept, result.rejected, result.failed) == (4, Counter(), Counter())
    assert {r["model"] for r in srv.requests} == {"teacher-model"}
    assert {r["authorization"] for r in srv.requests} == {"Bearer secret"}
    assert (
        "Generate a four-stage reasoning process"
        in srv.requests[0]["messages"][0]["content"][1]["text"]
    )
    out = load_dataset(tmp_path / "out")
    assert sorted(s.id for s in out) == ["s0", "s1", "s2", "s3"]
    for s in out:
        assert s.cot == template_cot(s, "full", 2)
        assert (out.root / s.image).read_bytes() == (root / "images" / f"{s.id}.png").read_bytes()


def test_http_500_twice_is_retried(data, tmp_path):
    root, samples = data
    flaky = lambda sid, attempt: ("status", 500) if attempt <= 2 else ("ok", None)  # noqa: E731
    with ChatServer(samples, flaky, template_reply) as srv:
        result = build_cot(
            root, tmp_path / "out", teacher(srv.url), RulesValidator(), workers=2, progress=False
        )
    assert result.kept == 4 and not result.failed
    assert srv.calls == Counter({s.id: 3 for s in samples})


def test_http_always_500_is_recorded_failed(data, tmp_path, capsys):
    root, samples = data
    with ChatServer(samples, lambda sid, a: ("status", 500), template_reply) as srv:
        args = ["--in", str(root), "--out", str(tmp_path / "out"), "--teacher", srv.url]
        args += ["--retries", "1", "--timeout", "0.3", "--backoff", "0.01", "--no-progress"]
        assert build_main(args) == 1
    assert srv.calls == Counter({s.id: 2 for s in samples})
    failed = [obj for _, obj in iter_jsonl(tmp_path / "out" / FAILED_FILE)]
    assert sorted(f["id"] for f in failed) == ["s0", "s1", "s2", "s3"]
    assert all("HTTP 500" in f["reason"] for f in failed)
    assert (tmp_path / "out" / "samples.jsonl").read_text() == ""
    assert "kept 0" in capsys.readouterr().out


def test_client_error_is_not_retried(data):
    root, samples = data
    image = (root / samples[0].image).read_bytes()
    with ChatServer(samples, lambda sid, a: ("status", 401), template_reply) as srv:
        client = ChatClient(srv.url, "m", retries=3, **FAST)
        with pytest.raises(EndpointError, match="HTTP 401"):
            client.complete(teacher_messages(samples[0], image, "image/png"))
    assert srv.calls == Counter({"s0": 1})


def test_slow_endpoint_times_out_then_rerun_completes(data, tmp_path):
    root, samples = data
    slow = lambda sid, a: ("sleep", 1.0) if sid == "s2" else ("ok", None)  # noqa: E731
    with ChatServer(samples, slow, template_reply) as srv:
        result = build_cot(
            root,
            tmp_path / "out",
            teacher(srv.url, retries=1),
            RulesValidator(),
            workers=2,
            progress=False,
        )
    assert result.kept == 3 and sum(result.failed.values()) == 1
    assert srv.calls["s2"] == 2
    (failed,) = [obj for _, obj in iter_jsonl(tmp_path / "out" / FAILED_FILE)]
    assert failed["id"] == "s2" and "timed out" in failed["reason"]
    assert sorted(s.id for s in load_dataset(tmp_path / "out")) == ["s0", "s1", "s3"]
    with ChatServer(samples, ok_always, template_reply) as srv:
        again = build_cot(
            root, tmp_path / "out", teacher(srv.url), RulesValidator(), progress=False
        )
    assert (again.kept, again.already) == (1, 3)
    assert srv.calls == Counter({"s2": 1})  # finished rows are not asked again
    assert sorted(s.id for s in load_dataset(tmp_path / "out")) == ["s0", "s1", "s2", "s3"]
    assert (tmp_path / "out" / FAILED_FILE).read_text() == ""


def test_resume_after_interruption_no_duplicates(data, tmp_path):
    root, samples = data
    out = tmp_path / "out"
    with ChatServer(samples, ok_always, template_reply) as srv:
        first = build_cot(root, out, teacher(srv.url), RulesValidator(), limit=2, progress=False)
        assert first.kept == 2
        with (out / "samples.jsonl").open("a") as fh:  # a crash mid-line
            fh.write('{"id": "s2", "ima')
        second = build_cot(root, out, teacher(srv.url), RulesValidator(), workers=2, progress=False)
    assert (second.kept, second.already) == (2, 2)
    assert srv.calls == Counter({s.id: 1 for s in samples})
    ids = [obj["id"] for _, obj in iter_jsonl(out / "samples.jsonl")]
    assert sorted(ids) == ["s0", "s1", "s2", "s3"]


def test_wrong_numbers_from_teacher_are_rejected_with_reason(data, tmp_path):
    root, samples = data

    def sloppy(s: Sample, body: dict) -> str:
        text = full_response(s)
        return (
            re.sub(r"(ax_avg = \([^)]*\)/6 = )[-\d.]+", r"\g<1>9.99", text)
            if s.id == "s1"
            else text
        )

    with ChatServer(samples, ok_always, sloppy) as srv:
        result = build_cot(
            root, tmp_path / "out", teacher(srv.url), RulesValidator(), progress=False
        )
        rerun = build_cot(
            root, tmp_path / "out", teacher(srv.url), RulesValidator(), progress=False
        )
    assert result.kept == 3
    assert result.rejected == Counter({"average acceleration ax stated #, computed #": 1})
    (rej,) = [obj for _, obj in iter_jsonl(tmp_path / "out" / REJECTED_FILE)]
    assert rej["id"] == "s1" and rej["reason"].startswith("average acceleration ax stated")
    assert (rerun.kept, rerun.already) == (0, 4)  # a rejected row is decided, not retried


def test_http_judge_threshold(data, tmp_path):
    root, samples = data
    scores = {"s0": 9, "s1": 3, "s2": 7, "s3": 10}

    def verdict(s: Sample, body: dict) -> str:
        assert "The chain to check" in body["messages"][0]["content"][1]["text"]
        return f'Sure. {{"score": {scores[s.id]}, "reason": "checked {s.id}"}}'

    with ChatServer(samples, ok_always, verdict) as srv:
        judge = HttpJudge(ChatClient(srv.url, "judge", **FAST), threshold=7)
        result = build_cot(root, tmp_path / "out", TemplateTeacher(), judge, progress=False)
    assert result.kept == 3 and result.rejected == Counter({"judge score below threshold": 1})
    (rej,) = [obj for _, obj in iter_jsonl(tmp_path / "out" / REJECTED_FILE)]
    assert rej == {
        "id": "s1",
        "reason": "judge score 3 < 7: checked s1",
        "response": rej["response"],
    }


def test_cli_template_and_bad_input(data, tmp_path, capsys):
    root, _ = data
    out = tmp_path / "out"
    assert (
        build_main(["--in", str(root), "--out", str(out), "--style", "brief", "--no-progress"]) == 0
    )
    assert "kept 4" in capsys.readouterr().out
    assert all(s.cot.startswith("obs: ") for s in load_dataset(out))
    (root / "images" / "s1.png").unlink()
    assert build_main(["--in", str(root), "--out", str(tmp_path / "o2"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "samples.jsonl:2" in err and "image" in err
    assert build_main(["--in", str(root), "--out", str(out), "--teacher", "ftp://x"]) == 2
    assert "http(s) URL" in capsys.readouterr().err
    assert (
        build_main(
            ["--in", str(root), "--out", str(out), "--teacher", "http://h", "--style", "brief"]
        )
        == 2
    )


def test_judge_cannot_keep_a_wrong_answer(data, tmp_path):
    root, samples = data

    def off_by_one(s: Sample, image: bytes, mime: str) -> str:
        return format_response(template_cot(s, "full", 2), s.future + 1.0, 2)

    with ChatServer(samples, ok_always, lambda s, b: '{"score": 10, "reason": "great"}') as srv:
        judge = HttpJudge(ChatClient(srv.url, "judge", **FAST), threshold=7)
        result = build_cot(root, tmp_path / "out", off_by_one, judge, progress=False)
    assert result.kept == 0 and not srv.calls  # rejected before the judge is asked
    assert result.rejected == Counter({"final answer waypoint # x stated #, target #": 4})
