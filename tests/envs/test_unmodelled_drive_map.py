"""The robot's ``unmodelled`` drive friction, measured on the simulated plant (constant
commands, no disturbance, no noise): at the scenario's size each drive's realised speed
still rises with its command over the whole input range, and at twice the size (the
sweep's ``unmodelled@2``) the turning drive's does not: it peaks below the input limit
and falls after it, a gain reversal that no input-disturbance estimate can follow (the
cause of every NMPC variant's failures there, docs/mixed.md)."""

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.evaluation.scenarios import get_scenario

ROBOT = "nmpc_gym/MobileRobot-v0"
COMMANDS = np.linspace(0.05, 1.0, 20)  # actions: a fraction of the input's upper limit


def _realised(scenario: str, drive: int) -> np.ndarray:
    """The speed each command of ``drive`` (0: v [m/s], 1: omega [rad/s]) realises:
    the state's rate over 5 samples from rest."""
    kwargs = get_scenario(scenario).make_kwargs(ROBOT)
    kwargs.update(disturbance=False, measurement_noise=False)
    env = gym.make(ROBOT, **kwargs)
    base = env.unwrapped
    out = []
    for a in COMMANDS:
        env.reset(seed=0)
        x0 = base.state.copy()
        action = np.zeros(2, dtype=np.float32)
        action[drive] = a
        for _ in range(5):
            env.step(action)
        dx = base.state - x0
        out.append((np.hypot(dx[0], dx[1]) if drive == 0 else dx[2]) / (5 * base.dt))
    env.close()
    return np.array(out)


@pytest.mark.parametrize("drive", [0, 1])
def test_each_drive_is_monotone_at_the_scenarios_size(drive):
    for scenario in ("default", "unmodelled"):
        speed = _realised(scenario, drive)
        assert np.all(np.diff(speed) > 0), (scenario, speed)
    # the unmodelled friction takes speed away everywhere
    assert np.all(_realised("unmodelled", drive) < _realised("default", drive))


def test_at_twice_the_size_the_turning_drive_turns_slower_when_commanded_faster():
    omega = _realised("unmodelled@2", 1)
    peak = int(np.argmax(omega))
    high = 2.0 * COMMANDS  # the turn-rate command [rad/s] (limit 2 rad/s)
    assert 1.4 <= high[peak] <= 1.8 and 0.68 <= omega[peak] <= 0.74, (high[peak], omega[peak])
    assert np.all(np.diff(omega[peak:]) < 0) and omega[-1] < omega[peak] - 0.03
    assert np.all(np.diff(_realised("unmodelled@2", 0)) > 0)  # the forward drive is not
