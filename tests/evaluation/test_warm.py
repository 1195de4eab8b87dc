"""``nmpc-gym compile``: every plant's kernels into numba's cache."""

from __future__ import annotations

import pytest

from nmpc_gym.commands import main as nmpc_gym_main
from nmpc_gym.evaluation.warm import main


def test_compile_command_is_listed(capsys):
    assert nmpc_gym_main(["--help"]) == 0
    assert "compile" in capsys.readouterr().out


def test_unknown_env_and_bad_jobs_are_refused(capsys):
    with pytest.raises(SystemExit):
        main(["nmpc_gym/NoSuchEnv-v0"])
    assert "unknown env ids ['nmpc_gym/NoSuchEnv-v0']" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--jobs", "0"])
    assert "--jobs must be >= 1" in capsys.readouterr().err


def test_compile_one_env(capsys):
    # with the cache warm (the set-up compiled it) this loads: a few seconds
    assert main(["nmpc_gym/MobileRobot-v0", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "nmpc_gym/MobileRobot-v0 ready in" in out and "done in" in out
