"""CPU affinity and real-time scheduling: asked for, applied where the OS grants it, and
reported either way."""

from __future__ import annotations

import os

import pytest

from nmpc_gym.realtime.scheduling import Scheduling, apply_scheduling


def test_nothing_asked_changes_nothing_and_reports_the_current_state():
    before = sorted(os.sched_getaffinity(0))
    report = apply_scheduling(Scheduling())
    assert report["cpus"] == before and report["affinity_granted"] is None
    assert report["realtime_granted"] is None and report["errors"] == []
    assert report["policy"] == "SCHED_OTHER"


def test_affinity_is_applied_and_reported():
    before = sorted(os.sched_getaffinity(0))
    try:
        report = apply_scheduling(Scheduling(cpus=(before[0],)))
        assert report["affinity_granted"] is True and report["cpus"] == [before[0]]
        assert sorted(os.sched_getaffinity(0)) == [before[0]]
    finally:
        os.sched_setaffinity(0, before)


def test_an_impossible_request_is_refused_and_reported_not_raised():
    before = sorted(os.sched_getaffinity(0))
    report = apply_scheduling(Scheduling(cpus=(4096,)))
    assert report["affinity_granted"] is False and "affinity" in report["errors"][0]
    assert sorted(os.sched_getaffinity(0)) == before


def test_realtime_priority_is_granted_or_reported_refused():
    """In a child process (a granted SCHED_FIFO must not leak into the test run)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        report = pool.apply(apply_scheduling, (Scheduling(priority=10),))
    if report["realtime_granted"]:
        assert report["policy"] == "SCHED_FIFO" and report["errors"] == []
    else:
        assert report["realtime_granted"] is False and "SCHED_FIFO" in report["errors"][0]
        assert report["policy"] == "SCHED_OTHER"


@pytest.mark.parametrize("kwargs", [{"cpus": ()}, {"cpus": (-1,)}, {"cpus": (True,)},
                                    {"priority": 100}, {"priority": -1}, {"priority": 1.5}])
def test_bad_requests_are_refused(kwargs):
    with pytest.raises(ValueError, match="Scheduling"):
        Scheduling(**kwargs)


def test_the_command_line_takes_cpus_and_priority():
    from nmpc_gym.realtime.__main__ import build_parser

    args = build_parser().parse_args(["--env", "arm", "--plant-cpus", "0",
                                      "--controller-cpus", "1,0", "--realtime-priority", "5"])
    assert args.plant_cpus == (0,) and args.controller_cpus == (1, 0)
    assert args.realtime_priority == 5
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--env", "arm", "--plant-cpus", "a"])
