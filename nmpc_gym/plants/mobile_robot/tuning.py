"""The mobile robot's documented NMPC + EKF defaults (its ``tuning`` declaration): N = 10
at T = 20 ms, position weighted 1e4 m^-2, speed deviations from the reference robot's 1;
the EKF's noise densities [unit / sqrt(s)], initial stds and measurement noise, with the
"constant plus linear" disturbance model."""

from dataclasses import replace

from nmpc_gym.agents.estimator_settings import EstimatorSettings
from nmpc_gym.agents.ocp import NMPCSettings
from nmpc_gym.agents.tuning import PlantTuning

#: The NMPC's settings (2 tracked outputs, 3 states, 2 inputs).
# heading error weighted 30 (`nmpc-gym tune --stage weights` on the default
# scenario's training seeds 1000-1007: the first release's 1e2 is 4 % worse;
# reports/tuning_weights.json)
NMPC = NMPCSettings(
    ny=2, nx=3, nu=2,
    horizon=10,
    output_weight=(1e4, 1e4), terminal_output_weight=(1e4, 1e4),
    state_weight=(0.0, 0.0, 30.0), terminal_state_weight=(0.0, 0.0, 30.0),
    input_weight=(1.0, 1.0),
)

#: The EKF's settings.
ESTIMATOR = EstimatorSettings(
    q_state=(2e-3, 2e-3, 3e-3), q_disturbance=(0.005, 0.01),
    q_disturbance_rate=(0.002, 0.004), r=(5e-3, 5e-3, 5e-3),
    p0_state=(0.05, 0.05, 0.1), p0_disturbance=(0.05, 0.1),
    p0_disturbance_rate=(0.005, 0.01), n_sub=1,
    disturbance_model="constant_plus_linear",
)

#: The adaptive NMPC's EKF.
# the robot's params do not enter its kinematics: only R adapts (memory about
# 1 / 0.02 samples = 1 s)
ADAPTIVE = replace(ESTIMATOR, adaptive_noise=0.02, noise_bounds=(0.5, 10.0))

TUNING = PlantTuning(nmpc=NMPC, estimator=ESTIMATOR, adaptive=ADAPTIVE)
