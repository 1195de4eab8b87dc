"""The arm's documented NMPC + EKF defaults (its ``tuning`` declaration): the paper's
N = 10 at T = 25 ms, joint angles weighted 1e4 rad^-2, torques 1e-4 (N*m)^-2 on ``|u|^2``
(eq. 1), joint speeds beyond 7 rad/s penalised (the env terminates at 8); the EKF's noise
densities [unit / sqrt(s)], initial stds and measurement noise (the encoders' 0.5 mrad)."""

from dataclasses import replace

from nmpc_gym.agents.estimator_settings import EstimatorSettings
from nmpc_gym.agents.ocp import NMPCSettings
from nmpc_gym.agents.tuning import PlantTuning

#: The NMPC's settings (2 tracked outputs, 4 states, 2 inputs).
# joint-velocity errors weighted 1 (the first release's 10 is scale 10 of `python -m
# nmpc_gym.evaluation.tune --stage weights`; the default scenario's training seeds 1000-1007
# are 8 % better at 1 and flat below it; reports/tuning_weights.json)
NMPC = NMPCSettings(
    ny=2, nx=4, nu=2,
    horizon=10,
    output_weight=(1e4, 1e4), terminal_output_weight=(1e4, 1e4),
    state_weight=(0.0, 0.0, 1.0, 1.0), terminal_state_weight=(0.0, 0.0, 1.0, 1.0),
    input_weight=(1e-4, 1e-4), penalty_weight=1e3, penalty_limit=7.0,
)

#: The EKF's settings.
ESTIMATOR = EstimatorSettings(
    q_state=(1e-4, 1e-4, 0.05, 0.05), q_disturbance=(1.0, 0.5),
    q_disturbance_rate=(0.5, 0.2), r=(5e-4, 5e-4),
    p0_state=(0.01, 0.01, 0.5, 0.5), p0_disturbance=(5.0, 2.0),
    p0_disturbance_rate=(0.5, 0.2), n_sub=10, disturbance_model="constant",
)

#: The adaptive NMPC's EKF.
# a payload changes the second link's mass (the lumped parameter estimated), wear
# and temperature the joint friction (its levels scaled by one estimated factor);
# R adapts with a memory of about 1 / 0.02 samples = 0.5 s
ADAPTIVE = replace(
    ESTIMATOR,
    estimated_params=("m2", "friction_scale"), q_params=(0.05, 0.02),
    p0_params=(1.5, 0.3), param_bounds=((2.0, 12.0), (0.2, 5.0)),
    adaptive_noise=0.02, noise_bounds=(0.5, 10.0),
)



def neuro_fuzzy_friction():
    """The shipped neuro-fuzzy model of the arm's friction (identified on
    ``nmpc_gym/Arm-v0``), its tanh switch as smooth as the controllers' default friction
    model's (``nmpc-nf``)."""
    from nmpc_gym.models.friction_files import load_shipped_neuro_fuzzy_friction
    from nmpc_gym.plants.arm.model import ARM_SPEC

    return load_shipped_neuro_fuzzy_friction(ARM_SPEC.controller_friction().smoothing_velocity)


TUNING = PlantTuning(nmpc=NMPC, estimator=ESTIMATOR, adaptive=ADAPTIVE,
                     neuro_fuzzy=neuro_fuzzy_friction)
