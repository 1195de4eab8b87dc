"""The results file's records are checked field by field on load: a record of another
version, a mistyped or out-of-range value, a non-object or garbage is set aside (with a
backup) and its episode run again, never reused; a fuzz test over arbitrary lines."""

from __future__ import annotations

import copy
import json
import math
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nmpc_gym.evaluation.metrics import aggregate
from nmpc_gym.evaluation.records import (
    TIMING_FIELDS,
    ResultsFile,
    record_key,
    validate_record,
)
from nmpc_gym.evaluation.run import make_tasks, run_tasks

ROBOT = "nmpc_gym/MobileRobot-v0"


def robot_tasks():
    """Three 5-sample episodes of the zero policy and one of NMPC on the mobile robot."""
    return (make_tasks([ROBOT], ["default"], ["zero"], episodes=3, seed=0, max_episode_steps=5)
            + make_tasks([ROBOT], ["default"], ["nmpc"], episodes=1, seed=0,
                         max_episode_steps=5))


def seed_part(record: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


def by_key(records) -> dict[tuple, dict[str, Any]]:
    return {record_key(r): seed_part(r) for r in records}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[list[str], list[dict[str, Any]]]:
    """The lines and records of a clean run of :func:`robot_tasks`."""
    path = tmp_path_factory.mktemp("ref") / "results.jsonl"
    records = run_tasks(robot_tasks(), path, progress=False)
    return path.read_text().splitlines(), records


def test_every_record_an_episode_writes_validates(reference):
    lines, records = reference
    assert len(lines) == len(robot_tasks()) == 4
    for line in lines:
        validate_record(json.loads(line))
    nmpc = next(r for r in records if r["agent"] == "nmpc")
    zero = next(r for r in records if r["agent"] == "zero")
    assert nmpc["solver"] is not None and zero["solver"] is None  # both shapes covered


# ---------------------------------------------------------------------- the cases
def _key_fields_only(record: dict[str, Any]) -> dict[str, Any]:
    keep = ("env_id", "scenario", "agent", "seed", "max_episode_steps", "train_seed", "model")
    return {k: record[k] for k in keep}


def _with(field: str, value: Any):
    def change(record: dict[str, Any]) -> dict[str, Any]:
        return {**record, field: value}
    return change


@pytest.mark.parametrize("damage, why", [
    (_key_fields_only, "not a record of this version; missing label, env_kwargs"),
    (_with("rms_error", "oops"), "rms_error"),
    (_with("seed", 7.9), "seed"),
    (_with("seed", "8"), "seed"),
    (_with("seed", math.inf), "seed"),  # written as Infinity; "1e999" reads the same
    (_with("seed", True), "seed"),
    (_with("seed", -1), "seed"),
    (_with("steps", -3), "steps"),
    (_with("terminated", "no"), "terminated"),
    (_with("solver", {"p50": 0.1}), "solver"),
    (_with("surprise", 1), "unknown 'surprise'"),
])
def test_a_bad_record_is_set_aside_and_its_episode_run_again(reference, tmp_path, damage, why):
    lines, records = reference
    path = tmp_path / "results.jsonl"
    bad = damage(json.loads(lines[1]))
    path.write_text("\n".join([lines[0], json.dumps(bad), *lines[2:]]) + "\n")
    with pytest.raises((ValueError, TypeError), match=why):
        validate_record(bad)
    messages: list[str] = []
    got = run_tasks(robot_tasks(), path, progress=False, report=messages.append)
    assert by_key(got) == by_key(records)
    assert len(messages) == 1 and "line 2" in messages[0] and why in messages[0]
    backups = list(tmp_path.glob("results.jsonl.corrupt-*"))
    assert len(backups) == 1 and json.dumps(bad) in backups[0].read_text()
    now = path.read_text().splitlines()
    assert len(now) == 4 and {record_key(json.loads(line)) for line in now} == {
        t.key for t in robot_tasks()}
    aggregate([r for r in got if r["agent"] == "zero"], reps=10)  # the leaderboard reads them
    again: list[str] = []  # the next resume: clean, nothing reported
    assert by_key(run_tasks(robot_tasks(), path, progress=False, report=again.append)) == \
        by_key(records) and again == []


def test_a_seed_of_1e999_in_the_text_is_refused(reference, tmp_path):
    lines, _ = reference
    path = tmp_path / "results.jsonl"
    text = lines[0].replace('"seed": 0', '"seed": 1e999')
    assert text != lines[0]
    path.write_text(text + "\n")
    assert ResultsFile(path).load(lambda msg: None) == []


# ---------------------------------------------------------------------- the fuzzer
#: Fields of a fixed set of sub-fields (a missing one is an error).
FIXED = ((), ("constraints",), ("constraints", "input_saturation"), ("constraints", "state"),
         ("solver",))
#: The one numeric field that may be negative.
SIGNED = {("return",)}


def _nodes(obj: Any, path: tuple = ()) -> Iterator[tuple[tuple, Any]]:
    """Every (path, value) of a record below its top level."""
    if path:
        yield path, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _nodes(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _nodes(v, (*path, i))


def _set(record: dict[str, Any], path: tuple, value: Any) -> None:
    node = record
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value


def _wrong_values(path: tuple, value: Any) -> list[Any]:
    """Values that are never valid where ``value`` is: another JSON type, or out of
    range (negative, fractional or huge integers, non-finite numbers)."""
    if isinstance(value, bool):
        return ["yes", 1, 0.5, [], {}]
    if isinstance(value, int):
        return ["8", 7.9, 8.0, True, [], {"a": 1}, math.inf, math.nan, -1, 2**64]
    if isinstance(value, float):
        out = ["oops", True, [1.0], {}, math.inf, -math.inf, math.nan]
        return out if path in SIGNED else [*out, -1.0, -1e-300]
    if isinstance(value, str):
        return [1, 2.5, True, [], {}, ["a"]]
    if value is None:
        return [[1], {"z": 1}, True]
    return ["x", 3, True]  # a dict or a list


@st.composite
def bad_records(draw, valid: dict[str, Any]) -> str:
    """One line of a record with a field removed, retyped or out of range, or an unknown
    field added."""
    record = copy.deepcopy(valid)
    how = draw(st.sampled_from(["remove", "retype", "add"]))
    if how == "remove":
        parents = [p for p in FIXED if isinstance(_get(record, p), dict)]
        parent = draw(st.sampled_from(parents))
        node = _get(record, parent)
        del node[draw(st.sampled_from(sorted(node)))]
    elif how == "add":
        record[draw(st.text(min_size=1, max_size=8).filter(lambda k: k not in valid))] = 1
    else:
        path, value = draw(st.sampled_from(list(_nodes(record))))
        _set(record, path, draw(st.sampled_from(_wrong_values(path, value))))
    return json.dumps(record)


def _get(record: dict[str, Any], path: tuple) -> Any:
    for part in path:
        record = record[part]
    return record


_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(),
                     lambda inner: st.lists(inner, max_size=3)
                     | st.dictionaries(st.text(max_size=5), inner, max_size=3), max_leaves=8)


def garbage_lines(valid_lines: list[str]) -> st.SearchStrategy[bytes]:
    """Lines that are not records: non-objects, arbitrary objects, bytes, cut records,
    numbers too big to read, deep nesting."""
    cut = st.sampled_from(valid_lines).flatmap(
        lambda line: st.integers(1, len(line) - 1).map(lambda k: line[:k]))
    return st.one_of(
        _json.filter(lambda v: not isinstance(v, dict)).map(json.dumps),
        st.dictionaries(st.text(max_size=8), _json, max_size=4).map(json.dumps),
        st.binary(max_size=60).map(lambda b: b.decode("latin-1")),
        cut,
        st.just('{"seed": 1' + "0" * 5000 + "}"),
        st.just("[" * 50_000),
        st.just(valid_lines[0].replace('"seed": 0', '"seed": 1e999')),
    ).map(lambda s: s.encode("utf-8", "surrogateescape").replace(b"\n", b" "))


def file_lines(valid_lines: list[str]):
    """``(lines of the file, the valid records among them)``: the valid lines (each at
    most once, in any order) mixed with bad ones."""
    records = [json.loads(line) for line in valid_lines]
    bad = st.one_of(garbage_lines(valid_lines),
                    st.sampled_from(records).flatmap(bad_records).map(str.encode))

    @st.composite
    def build(draw) -> tuple[list[bytes], list[dict[str, Any]]]:
        keep = draw(st.permutations(range(len(valid_lines))))[:draw(st.integers(0, 4))]
        lines = [("good", i) for i in keep] + [("bad", b) for b in draw(st.lists(bad,
                                                                                max_size=6))]
        lines = draw(st.permutations(lines))
        data = [valid_lines[x].encode() if kind == "good" else x for kind, x in lines]
        return data, [records[x] for kind, x in lines if kind == "good"]

    return build()


def test_the_loader_keeps_exactly_the_valid_records(reference):
    lines, _ = reference

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
    @given(file_lines(lines))
    def check(case):
        data, expected = case
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "results.jsonl"
            path.write_bytes(b"\n".join(data))
            results = ResultsFile(path)
            got = results.load(lambda msg: None)
            assert got == expected
            assert len(results.corrupted) == sum(bool(d.strip()) for d in data) - len(expected)

    check()


def test_a_resumed_run_of_a_fuzzed_file_ends_with_exactly_the_expected_episodes(reference):
    lines, records = reference
    expected = by_key(records)
    keys = {t.key for t in robot_tasks()}

    @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
    @given(file_lines(lines))
    def check(case):
        data, _ = case
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "results.jsonl"
            path.write_bytes(b"\n".join(data))
            got = run_tasks(robot_tasks(), path, progress=False, report=lambda msg: None)
            assert by_key(got) == expected
            # blank lines are no records: the loader skips them (and keeps them where it
            # has nothing to set aside)
            final = [json.loads(line) for line in path.read_text().splitlines()
                     if line.strip()]
            for record in final:
                validate_record(record)
            assert len(final) == len(keys) and {record_key(r) for r in final} == keys

    check()
