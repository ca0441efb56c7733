"""Dataset directory reading, validation and writing (r2dist.data.io)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from r2dist.data.io import (
    DatasetError,
    DatasetWriter,
    dumps_sample,
    iter_jsonl,
    load_dataset,
    sample_from_json,
)
from r2dist.data.schema import EgoState, Sample
from r2dist.data.validate import MAX_DISTANCE_M


def make_sample(sid: str = "s0", speed: float = 5.0) -> Sample:
    history = tuple(
        EgoState(
            t=-0.5 * k,
            x=-speed * 0.5 * k,
            y=0.0,
            heading=0.0,
            speed=speed,
            accel=(0.0, 0.0),
            steering=0.0,
        )
        for k in range(5, -1, -1)
    )
    future = np.array([[speed * 0.5 * k, 0.1 * k] for k in range(1, 7)])
    agents = tuple(((10.0 + k, 3.5, 4.5, 1.9, 0.0),) for k in range(6))
    return Sample(
        id=sid,
        image=f"images/{sid}.png",
        history=history,
        future=future,
        agents=agents,
        cot=None,
        meta={"source": "test", "scenario": "cruise", "cues": {"lead_gap": None}},
    )


def write_dataset(root: Path, n: int = 3) -> Path:
    with DatasetWriter(root) as w:
        for i in range(n):
            w.add(make_sample(f"s{i}", speed=float(i)), Image.new("RGB", (8, 8), (i, 0, 0)))
    return root


def rows(root: Path) -> list[dict]:
    return [obj for _, obj in iter_jsonl(root / "samples.jsonl")]


def rewrite(root: Path, objs: list[dict]) -> None:
    (root / "samples.jsonl").write_text("".join(json.dumps(o) + "\n" for o in objs))


def expect_error(root: Path, line: int, field: str | None) -> DatasetError:
    with pytest.raises(DatasetError) as info:
        load_dataset(root)
    err = info.value
    assert err.path == str(root / "samples.jsonl")
    assert err.line == line
    assert err.field == field
    assert str(err).startswith(f"{root / 'samples.jsonl'}:{line}: ")
    if field is not None:
        assert f"field '{field}'" in str(err)
    return err


def test_round_trip(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds")
    ds = load_dataset(root)
    assert [s.id for s in ds] == ["s0", "s1", "s2"]
    orig = make_sample("s2", speed=2.0)
    got = ds.by_id()["s2"]
    assert got.to_json() == orig.to_json()
    assert got.speed == 2.0
    assert ds.load_image(got).getpixel((0, 0)) == (2, 0, 0)
    # Passing the jsonl file itself works too.
    assert len(load_dataset(root / "samples.jsonl")) == 3


def test_writer_is_deterministic_and_accepts_dicts(tmp_path: Path) -> None:
    a, b = write_dataset(tmp_path / "a"), tmp_path / "b"
    with DatasetWriter(b) as w:
        for i in range(3):
            png = (a / "images" / f"s{i}.png").read_bytes()
            w.add(make_sample(f"s{i}", speed=float(i)).to_json(), png)
    for rel in ["samples.jsonl", "images/s0.png", "images/s2.png"]:
        assert (a / rel).read_bytes() == (b / rel).read_bytes()


def test_writer_append_keeps_rows_and_rejects_duplicates(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds", n=2)
    with DatasetWriter(root, append=True) as w:
        w.add(make_sample("s9"), Image.new("RGB", (4, 4)))
        with pytest.raises(DatasetError, match="duplicate id 's0'"):
            w.add(make_sample("s0"), Image.new("RGB", (4, 4)))
    assert [s.id for s in load_dataset(root)] == ["s0", "s1", "s9"]


def test_writer_rejects_bad_sample_with_line(tmp_path: Path) -> None:
    obj = make_sample().to_json()
    obj["future"] = obj["future"][:5]
    with DatasetWriter(tmp_path / "ds") as w, pytest.raises(DatasetError) as info:
        w.add(obj, b"png")
    assert str(info.value).endswith(":1: field 'future': expected 6 waypoints, got 5")
    assert not (tmp_path / "ds" / "images" / "s0.png").exists()


def test_missing_image(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds")
    (root / "images" / "s1.png").unlink()
    err = expect_error(root, 2, "image")
    assert "s1.png" in str(err)
    assert len(load_dataset(root, check_images=False)) == 3


def test_five_waypoints(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds")
    objs = rows(root)
    objs[2]["future"].pop()
    rewrite(root, objs)
    err = expect_error(root, 3, "future")
    assert str(err).endswith("field 'future': expected 6 waypoints, got 5")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_numbers(tmp_path: Path, bad: float) -> None:
    root = write_dataset(tmp_path / "ds")
    objs = rows(root)
    objs[0]["history"][3]["speed"] = bad
    rewrite(root, objs)  # json.dumps writes NaN / Infinity, which Python's json reads back
    expect_error(root, 1, "history[3].speed")


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda o: o.__setitem__("id", 7), "id"),
        (lambda o: o["future"][1].__setitem__(0, "1.0"), "future[1][0]"),
        (lambda o: o["agents"][4][0].__setitem__(2, True), "agents[4][0][2]"),
        (lambda o: o.__setitem__("cot", ["x"]), "cot"),
        (lambda o: o["history"][0].__setitem__("accel", [0.0]), "history[0].accel"),
        (lambda o: o.__setitem__("agents", o["agents"][:5]), "agents"),
        (lambda o: o["agents"][0][0].pop(), "agents[0][0]"),
        (lambda o: o.pop("meta"), "meta"),
        (lambda o: o["meta"].pop("scenario"), "meta.scenario"),
        (lambda o: o["meta"]["cues"].__setitem__("lead_gap", math.nan), "meta.cues.lead_gap"),
        (lambda o: o.__setitem__("futures", []), "futures"),
        (lambda o: o["history"][0].pop("steering"), "history[0].steering"),
        (lambda o: o.__setitem__("history", []), "history"),
        (lambda o: o["history"][-1].__setitem__("x", 0.01), "history[5].x"),
        (lambda o: o["history"][-1].__setitem__("heading", 0.1), "history[5].heading"),
        (lambda o: o["history"][-1].__setitem__("t", -0.1), "history[5].t"),
        (lambda o: o["history"][2].__setitem__("t", -3.0), "history[2].t"),
        (lambda o: o["history"][2].__setitem__("speed", -1.0), "history[2].speed"),
        (lambda o: o.__setitem__("image", "/abs/x.png"), "image"),
    ],
)
def test_wrong_types_and_shapes(tmp_path: Path, edit, field: str) -> None:
    root = write_dataset(tmp_path / "ds")
    objs = rows(root)
    edit(objs[1])
    rewrite(root, objs)
    expect_error(root, 2, field)


def test_truncated_json(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds")
    lines = (root / "samples.jsonl").read_text().splitlines()
    lines[1] = lines[1][: len(lines[1]) // 2]
    (root / "samples.jsonl").write_text("\n".join(lines) + "\n")
    err = expect_error(root, 2, None)
    assert "invalid JSON" in str(err)


def test_not_an_object_line(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds")
    with (root / "samples.jsonl").open("a") as fh:
        fh.write("[1, 2]\n")
    assert "expected a JSON object, got list" in str(expect_error(root, 4, None))


def test_duplicate_id(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds")
    objs = rows(root)
    objs[2]["id"] = "s0"
    rewrite(root, objs)
    err = expect_error(root, 3, "id")
    assert "first on line 1" in str(err)


def test_blank_lines_keep_line_numbers(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "ds")
    text = (root / "samples.jsonl").read_text().replace("\n", "\n\n", 1)
    (root / "samples.jsonl").write_text(text)
    assert [n for n, _ in iter_jsonl(root / "samples.jsonl")] == [1, 3, 4]


def test_not_a_dataset_and_empty(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no samples.jsonl"):
        load_dataset(tmp_path)
    (tmp_path / "samples.jsonl").write_text("\n")
    with pytest.raises(DatasetError, match="no samples"):
        load_dataset(tmp_path)


finite = st.floats(-MAX_DISTANCE_M, MAX_DISTANCE_M, allow_nan=False)  # the physical bound


@settings(max_examples=50, deadline=None)
@given(
    future=st.lists(st.tuples(finite, finite), min_size=6, max_size=6),
    speeds=st.lists(st.floats(0, 40), min_size=1, max_size=8),
)
def test_json_round_trip_property(future, speeds) -> None:
    n = len(speeds)
    history = tuple(
        EgoState(
            t=0.5 * (k - n + 1),
            x=0.0 if k == n - 1 else -1.0,
            y=0.0,
            heading=0.0,
            speed=v,
            accel=(0.1, -0.1),
            steering=None,
        )
        for k, v in enumerate(speeds)
    )
    s = Sample(
        "p",
        "images/p.png",
        history,
        np.array(future),
        tuple(() for _ in range(6)),
        "c",
        {"source": "x", "scenario": "y"},
    )
    back = sample_from_json(json.loads(dumps_sample(s)))
    assert back.to_json() == s.to_json()
    np.testing.assert_array_equal(back.future, s.future)
