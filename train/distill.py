"""``python -m train.distill``: distil NMPC + adaptive EKF into an MLP policy by DAgger
(:func:`nmpc_gym.training.distill.main`)."""

import sys

from nmpc_gym.training.distill import main

if __name__ == "__main__":
    sys.exit(main())
