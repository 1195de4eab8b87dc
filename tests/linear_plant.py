"""A linear test plant with the kernel signatures of a plant description
(``nmpc_gym.plants.spec``): ``dx/dt = A x + B u`` with ``p = (A.ravel(), B.ravel())``,
tracked and measured outputs the first states, no penalty, no friction, always physical.
The solver and reference-solver tests check the NMPC machinery against LQR and IPOPT on
it; :func:`linear_kernels` are its kernels for a :class:`~nmpc_gym.plants.spec.PlantSpec`
(the simulator step is the generic RK4 on :func:`linear_rhs`)."""

from numba import njit

from nmpc_gym._numba import stable_keys
from nmpc_gym.plants.spec import PlantKernels, measure_first_states, track_first_states


@njit(cache=True)
def linear_rhs(x, ud, p, fk, fp, w, f):
    nx, nu = x.shape[0], ud.shape[0]
    for i in range(nx):
        acc = 0.0
        for j in range(nx):
            acc += p[i * nx + j] * x[j]
        for k in range(nu):
            acc += p[nx * nx + i * nu + k] * ud[k]
        f[i] = acc


@njit(cache=True)
def linear_rhs_jac(x, ud, p, fk, fp, w, f, Fx, Fu):
    linear_rhs(x, ud, p, fk, fp, w, f)
    nx, nu = x.shape[0], ud.shape[0]
    for i in range(nx):
        for j in range(nx):
            Fx[i, j] = p[i * nx + j]
        for k in range(nu):
            Fu[i, k] = p[nx * nx + i * nu + k]


@njit(cache=True)
def linear_penalty(x, p, pen, w, r, J):
    r[:] = 0.0
    J[:, :] = 0.0


@njit(cache=True)
def linear_friction_acting(x, ud, p, fk, fp, out):
    """No friction acts: ``out <- 0``."""
    out[:] = 0.0


@njit(cache=True)
def linear_status(x, ud, p, fk, fp, limits):
    """Every state is physical (code 0)."""
    return 0


# deterministic cache identities, so numba finds the specialisations again next run
stable_keys(linear_rhs, linear_rhs_jac, linear_penalty, linear_friction_acting, linear_status)

#: The tracked output: the first ``ny`` states.
linear_track = track_first_states


def linear_kernels() -> PlantKernels:
    """The linear plant's kernels (no ``step``: a spec fills in the generic RK4)."""
    return PlantKernels(rhs=linear_rhs, rhs_jac=linear_rhs_jac, track=linear_track,
                        measure=measure_first_states, penalty=linear_penalty,
                        friction_acting=linear_friction_acting, status=linear_status)
