"""Models shared by the plants: friction laws (:mod:`nmpc_gym.models.friction`), the
neuro-fuzzy friction model (:mod:`nmpc_gym.models.neuro_fuzzy`) and its fitting
(:mod:`nmpc_gym.models.friction_fit`). The plants themselves live in
:mod:`nmpc_gym.plants`, one package each."""

from nmpc_gym.models.friction import LinearFrictionParams, TakagiSugenoFriction

__all__ = ["LinearFrictionParams", "TakagiSugenoFriction"]
