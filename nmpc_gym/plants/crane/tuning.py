"""The crane's documented NMPC + EKF defaults (its ``tuning`` declaration), at the
paper's T = 2 ms: N = 10 (20 ms) is enough because the flatness torques of the planned
move carry the motion and the NMPC only corrects; load position weighted 1e6 m^-2,
torque deviations from the flatness torques 1e2 (N*m)^-2, the pushing-rope margin
L1^2 + L2^2 < 0.98 l^2 penalised; the EKF's noise densities [unit / sqrt(s)], initial
stds and measurement noise, with the "constant plus linear" disturbance model."""

from dataclasses import replace

from nmpc_gym.agents.estimator_settings import EstimatorSettings
from nmpc_gym.agents.ocp import NMPCSettings
from nmpc_gym.agents.tuning import PlantTuning

#: The NMPC's settings (2 tracked outputs, 6 states, 2 inputs).
# rope lengths 1e5, rates 1e3: `nmpc-gym tune --stage weights` on the
# default scenario's training seeds 1000-1007 (reports/tuning_weights.json; the
# first release's 1e4 / 1e2, scale 0.1 there, let the load drift where the ropes'
# geometry magnifies small rope-length errors, e.g. L1 of a few cm)
NMPC = NMPCSettings(
    ny=2, nx=6, nu=2,
    horizon=10,
    output_weight=(1e6, 1e6), terminal_output_weight=(1e6, 1e6),
    state_weight=(1e5, 1e5, 1e5, 1e3, 1e3, 1e3),
    terminal_state_weight=(1e5, 1e5, 1e5, 1e3, 1e3, 1e3),
    input_weight=(1e2, 1e2), penalty_weight=1e4, penalty_limit=0.98,
)

#: The EKF's settings.
ESTIMATOR = EstimatorSettings(
    q_state=(1e-5, 1e-4, 1e-4, 1e-3, 3e-4, 3e-4), q_disturbance=(1e-4, 1e-4),
    q_disturbance_rate=(3e-4, 3e-4), r=(1e-4, 1e-4, 2e-3, 2e-3),
    p0_state=(1e-3, 5e-3, 5e-3, 0.01, 0.01, 0.01), p0_disturbance=(1e-3, 1.5e-3),
    p0_disturbance_rate=(2e-4, 3e-4), n_sub=1, disturbance_model="constant_plus_linear",
)

#: The adaptive NMPC's EKF.
# the load mass is what a crane does not know (a new load every lift); R adapts
# with a memory of about 1 / 0.005 samples = 1 s, from a cautious start at 8x the
# documented noise (chosen by `nmpc-gym tune` on the default scenario's
# training seeds 1000-1007, with the state weights above; reports/tuning.json)
ADAPTIVE = replace(
    ESTIMATOR,
    estimated_params=("m",), q_params=(1e-3,), p0_params=(0.05,),
    param_bounds=((0.03, 0.4),), adaptive_noise=0.005, noise_bounds=(0.5, 10.0),
    initial_noise_scale=8.0,
)

TUNING = PlantTuning(nmpc=NMPC, estimator=ESTIMATOR, adaptive=ADAPTIVE)
