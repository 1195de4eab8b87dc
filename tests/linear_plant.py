"""A linear test plant with the kernel signatures of a plant description
(``nmpc_gym.plants.spec``): ``dx/dt = A x + B u`` with ``p = (A.ravel(), B.ravel())``,
tracked output the first ``ny`` states, no penalty. The solver and reference-solver tests
check the NMPC machinery against LQR and IPOPT on it."""

from numba import njit

from nmpc_gym._numba import stable_keys
from nmpc_gym.plants.spec import track_first_states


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


# deterministic cache identities, so numba finds the specialisations again next run
stable_keys(linear_rhs, linear_rhs_jac, linear_penalty)

#: The tracked output: the first ``ny`` states.
linear_track = track_first_states
