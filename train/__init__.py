"""The training programs (in a checkout: ``python -m train.rl``, ``train.sweep``,
``train.friction``); installed as ``nmpc-gym train``, ``nmpc-gym train-sweep``, ``nmpc-gym
train-friction``. Their library code is :mod:`nmpc_gym.training`."""
