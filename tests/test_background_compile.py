"""Compiling in a second process (nmpc_gym._background) and one specialisation for calls
with constant arguments (nmpc_gym._numba.ignore_literals)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from nmpc_gym._background import JOBS_ENV_VAR, BackgroundCompile, background_enabled
from nmpc_gym._numba import ignore_literals

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------- ignore_literals
def _scaled(v, table, j):
    return v * table[j, 0] + table[j, 1]


def test_constant_and_variable_arguments_share_one_specialisation():
    callee = ignore_literals(njit(_scaled))

    @njit
    def caller(v, table):
        total = callee(v, table, 0) + callee(v, table, 1)
        for j in range(table.shape[0]):
            total += callee(v, table, j)
        return total

    table = np.array([[2.0, 0.5], [-1.0, 3.0], [0.25, 0.0]])
    expected = sum(_scaled(0.7, table, j) for j in (0, 1, 0, 1, 2))
    assert caller(0.7, table) == pytest.approx(expected, rel=1e-15)
    assert len(callee.signatures) == 1
    assert "Literal" not in str(callee.signatures[0])


def test_without_it_numba_compiles_one_specialisation_per_constant():
    # the behaviour ignore_literals removes (if numba changes it, the helper is moot)
    callee = njit(_scaled)

    @njit
    def caller(v, table):
        return callee(v, table, 0) + callee(v, table, 1)

    caller(0.7, np.ones((2, 2)))
    assert len(callee.signatures) == 2


def test_ignore_literals_is_idempotent_and_checks_its_argument():
    d = njit(_scaled)
    assert ignore_literals(ignore_literals(d)) is d
    with pytest.raises(TypeError, match="numba.njit function"):
        ignore_literals(_scaled)


def test_shipped_friction_kernel_has_one_specialisation_for_constant_joints():
    from nmpc_gym.models.friction import LinearFrictionParams, linear_joint_friction

    fp = LinearFrictionParams.zero(2).as_array()

    @njit
    def both(v, fp):
        return linear_joint_friction(v, fp, 0)[0] + linear_joint_friction(v, fp, 1)[0]

    both(0.1, fp)
    assert all("Literal" not in str(s) for s in linear_joint_friction.signatures)


# ------------------------------------------------------------------ background compile
def _write(path: str, text: str) -> None:
    Path(path).write_text(text)


def _fail(message: str) -> None:
    raise RuntimeError(message)


def test_background_job_runs_the_function_in_another_process(tmp_path):
    target = tmp_path / "out.txt"
    job = BackgroundCompile(_write, str(target), "done", label="test job")
    assert job.wait(timeout=120)
    assert target.read_text() == "done"
    assert job.error is None and job.seconds > 0
    assert not job.running


def test_background_job_that_fails_reports_its_error(tmp_path):
    job = BackgroundCompile(_fail, "no plant here", label="failing job")
    assert not job.wait(timeout=120)
    assert "no plant here" in job.error


def test_background_job_can_be_cancelled():
    job = BackgroundCompile(__import__("time").sleep, 60.0, label="sleeper")
    job.cancel()
    assert not job.running
    assert job.seconds < 30


def test_unpicklable_arguments_raise_type_error():
    with pytest.raises(TypeError, match="picklable"):
        BackgroundCompile(_write, lambda: None, "x", label="bad")
    with pytest.raises(TypeError, match="callable"):
        BackgroundCompile("not a function", label="bad")


@pytest.mark.parametrize("value, expected", [("0", False), ("1", False), ("2", True),
                                             ("8", True)])
def test_jobs_variable(monkeypatch, value, expected):
    monkeypatch.setenv(JOBS_ENV_VAR, value)
    assert background_enabled() is expected


def test_jobs_variable_rejects_junk(monkeypatch):
    monkeypatch.setenv(JOBS_ENV_VAR, "many")
    with pytest.raises(ValueError, match=JOBS_ENV_VAR):
        background_enabled()


@pytest.mark.slow
def test_first_nmpc_steps_compile_the_setup_in_a_second_process(tmp_path):
    """From an empty cache the first sample starts the set-up's compile in a second
    process; the second sample loads it from the cache, and the actions equal those of a
    process that compiled everything itself."""
    script = textwrap.dedent("""
        import gymnasium as gym, numpy as np, nmpc_gym
        from nmpc_gym.agents import NMPCPolicy
        env = gym.make("nmpc_gym/MobileRobot-v0")
        obs, _ = env.reset(seed=3)
        policy = NMPCPolicy.for_env(env)
        for k in range(4):
            a, _ = policy.predict(obs, episode_start=np.array([k == 0]))
            obs, *_ = env.step(a)
            print(repr(a.tolist()))
    """)

    def run(cache: Path, jobs: str) -> subprocess.CompletedProcess:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), NMPC_GYM_CACHE_DIR=str(cache),
                   NMPC_GYM_COMPILE_NOTICES="1", **{JOBS_ENV_VAR: jobs})
        return subprocess.run([sys.executable, "-c", script], env=env, cwd=ROOT,
                              capture_output=True, text=True, timeout=1500, check=True)

    two = run(tmp_path / "two", "2")
    assert "control_setup in a second process meanwhile" in two.stderr
    assert "control_setup compiled in the second process" in two.stderr
    assert "compiled mobile_robot control_setup" not in two.stderr  # not compiled here
    one = run(tmp_path / "one", "1")
    assert "second process" not in one.stderr
    assert "compiled mobile_robot control_setup" in one.stderr
    assert two.stdout == one.stdout
