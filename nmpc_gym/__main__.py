"""``python -m nmpc_gym``: the ``nmpc-gym`` command (:mod:`nmpc_gym.commands`)."""

import sys

from nmpc_gym.commands import main

sys.exit(main())
