"""Plant parameters reject strings and other non-numbers with a TypeError naming the field
(issue 12: ``CraneParams(m='5')`` was reported as accepted)."""

import pytest

from nmpc_gym.plants.arm.model import ArmParams
from nmpc_gym.plants.crane.model import CraneParams
from nmpc_gym.plants.mobile_robot.model import MobileRobotParams


@pytest.mark.parametrize(
    ("cls", "field"),
    [(CraneParams, "m"), (CraneParams, "alpha"), (ArmParams, "m1"), (ArmParams, "l2"),
     (MobileRobotParams, "b"), (MobileRobotParams, "r")],
)
@pytest.mark.parametrize("value", ["5", b"5", None, True, [5.0], 5j])
def test_params_reject_non_numbers(cls, field, value):
    with pytest.raises(TypeError, match=rf"{field} must be a real number"):
        cls(**{field: value})


def test_huge_ints_are_a_value_error_not_an_overflow():
    from nmpc_gym.validation import check_number, check_numbers

    with pytest.raises(ValueError, match="finite"):
        check_numbers("x", (10**400, 1.0))
    with pytest.raises(ValueError, match="finite"):
        check_number("x", 10**400)
