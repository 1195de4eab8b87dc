"""The params' packed arrays: computed once per frozen instance, never stale."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

from nmpc_gym.plants.arm.model import ArmParams
from nmpc_gym.plants.crane.model import CraneParams
from nmpc_gym.plants.mobile_robot.model import MobileRobotParams


@pytest.mark.parametrize("cls", [ArmParams, CraneParams, MobileRobotParams])
def test_as_array_is_the_fields_and_follows_every_new_instance(cls):
    p = cls()
    fields = [f.name for f in dataclasses.fields(p)]
    first = p.as_array()
    np.testing.assert_array_equal(first, [getattr(p, n) for n in fields])
    first[0] = -1.0  # a caller's copy: the instance's values are untouched
    np.testing.assert_array_equal(p.as_array(), [getattr(p, n) for n in fields])
    q = dataclasses.replace(p, **{fields[0]: 2.0 * getattr(p, fields[0])})
    assert q.as_array()[0] == 2.0 * p.as_array()[0]
    for other in (copy.copy(q), copy.deepcopy(q), pickle.loads(pickle.dumps(q))):
        assert other == q
        np.testing.assert_array_equal(other.as_array(), q.as_array())
    assert hash(q) == hash(dataclasses.replace(q))
