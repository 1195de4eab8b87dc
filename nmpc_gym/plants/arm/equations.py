"""The arm of Section 2 of the paper, eq. (5)-(6), written as equations
(:mod:`nmpc_gym.plants.symbolic`) and generated: the same plant as the hand-written
kernels of :mod:`nmpc_gym.plants.arm.model` (the tests compare the two), so a plant from
equations can be checked against, and timed against, a hand-written one
(``benchmarks/generated_kernels.py``).

``H(q) ddq + h(q, dq) + h_f(dq) = tau + d`` in the mechanical form of the generator:
mass matrix ``H`` (the ``alpha`` terms of eq. 6), forces ``tau + d - h - h_f``; joint
friction ``h_f`` of joint ``j`` at its speed ``dq_j`` (the friction model's row ``j``);
tracked and measured output ``q``; penalties on joint speeds beyond the penalty's limit
[rad/s]; status ``joint_speed_limit`` when ``max |dq_j|`` exceeds the env's limit.

sympy is needed the first time in a process tree that the kernels are generated (then
they are read from the cache, see :mod:`nmpc_gym.plants.symbolic`).
"""

from __future__ import annotations

from functools import cache

from nmpc_gym.plants.arm.model import ArmModel, ArmParams
from nmpc_gym.plants.symbolic import Bound, PlantEquations, PlantSymbols, generate_plant

__all__ = ["arm_equations", "generated_arm"]


def arm_equations(s: PlantSymbols) -> PlantEquations:
    """The arm's equations in the symbols ``s`` (states ``q1, q2, dq1, dq2`` [rad, rad/s],
    inputs ``tau1, tau2`` [N*m], the :class:`~nmpc_gym.plants.arm.model.ArmParams`)."""
    import sympy as sp

    a1 = s.m1 * s.lc1**2 + s.m2 * (s.l1**2 + s.lc2**2) + s.I1 + s.I2
    a2 = s.m2 * s.l1 * s.lc2
    a3 = s.m2 * s.lc2**2 + s.I2
    a4 = s.g * (s.m1 * s.lc1 + s.m2 * s.l1)
    a5 = s.g * s.m2 * s.lc2
    c2, s2 = sp.cos(s.q2), sp.sin(s.q2)
    H = [[a1 + 2 * c2 * a2, a3 + c2 * a2],
         [a3 + c2 * a2, a3]]
    d = -s2 * a2  # D121 = D112 = D122 (NOTES erratum 3)
    c1, c12 = sp.cos(s.q1), sp.cos(s.q1 + s.q2)
    h1 = 2 * d * s.dq1 * s.dq2 + d * s.dq2**2 + c1 * a4 + c12 * a5
    h2 = -d * s.dq1**2 + c12 * a5
    forces = [s.tau1 - s.friction(0, s.dq1) - h1,
              s.tau2 - s.friction(1, s.dq2) - h2]
    return PlantEquations(
        rhs=[s.dq1, s.dq2], mass_matrix=H, forces=forces,
        measured={"q1": s.q1, "q2": s.q2}, tracked={"q1": s.q1, "q2": s.q2},
        penalty=[Bound(s.dq1, -s.limit, s.limit), Bound(s.dq2, -s.limit, s.limit)],
        status=[("joint_speed_limit", sp.Max(sp.Abs(s.dq1), sp.Abs(s.dq2)))],
    )


@cache
def generated_arm():
    """The arm's kernels generated from :func:`arm_equations`
    (:class:`~nmpc_gym.plants.symbolic.GeneratedPlant`; generated once, then cached)."""
    return generate_plant(arm_equations, name="arm_equations", states=ArmModel.state_names,
                          inputs=ArmModel.input_names, params_cls=ArmParams)
