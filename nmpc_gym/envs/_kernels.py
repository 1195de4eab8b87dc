"""The compiled environment step shared by every tracking env.

A step runs as one compiled call, :func:`tracking_env_step`, specialised to the plant by
its kernels (``nmpc_gym.models.spec.PlantKernels``) and friction model: it maps the
action to the input and adds the disturbance, integrates the plant (the spec's ``step``),
checks the new state (``status``), computes error, reward and the noisy measurement and
assembles the observation. ``static`` packs every float constant (layout
:func:`pack_static`); ``z = z_block[z_row]`` holds the step's standard-normal draws,
first ``nu`` disturbance-noise values, then one per measured output (the env draws them
in blocks of steps).

The returned buffer ``out`` holds, in order: the new state (nx), the commanded input
(nu), the disturbance (nu), the friction acting (nu), the tracking error (n_track), the
reference row (n_ref), the measurement (ny), the reward and the termination code.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Header of the packed constants: sizes, codes and scalars (then per-input blocks).
HEADER = ("nu", "ny", "n_track", "n_limits", "work_size", "code_lost", "code_diverged",
          "dt", "n_sub", "preview", "effort_weight", "cost_cap", "termination_penalty",
          "max_tracking_error", "nx")
N_HEADER = len(HEADER)


def pack_static(nu, ny, n_track, limits, work_size, code_lost, code_diverged, dt, n_sub,
                preview, effort_weight, cost_cap, termination_penalty, max_tracking_error,
                u_low, u_high, noise_std, error_scale, state_bounds, p) -> np.ndarray:
    """The ``static`` array: :data:`HEADER`, then u_low (nu), u_high (nu), d_offset (nu),
    d_slope (nu), d_std (nu) (the three disturbance blocks are set per episode by
    :func:`episode_block`), error_scale (n_track), noise_std (ny), limits (n_limits), the
    state bounds (nx) and the plant parameters."""
    head = [nu, ny, n_track, len(limits), work_size, code_lost, code_diverged, dt, n_sub,
            preview, effort_weight, cost_cap, termination_penalty, max_tracking_error,
            len(state_bounds)]
    return np.ascontiguousarray(np.concatenate([
        np.asarray(head, dtype=np.float64), u_low, u_high, np.zeros(3 * nu), error_scale,
        noise_std, np.asarray(limits, dtype=np.float64),
        np.asarray(state_bounds, dtype=np.float64), p,
    ]))


def episode_block(nu: int) -> slice:
    """Where the per-episode disturbance (offset, slope, std) sits in ``static``."""
    return slice(N_HEADER + 2 * nu, N_HEADER + 5 * nu)


@njit(cache=True)
def unpack(static):
    """Views of the packed constants (:func:`pack_static`): ``(sizes, scalars, u_low,
    u_high, d_offset, d_slope, d_std, error_scale, noise_std, limits, state_bounds, p)``
    with ``sizes =
    (nu, ny, n_track, n_limits, work_size, code_lost, code_diverged, n_sub, preview)`` and
    ``scalars = (dt, effort_weight, cost_cap, termination_penalty, max_tracking_error)``."""
    nu = int(static[0])
    ny = int(static[1])
    nt = int(static[2])
    nl = int(static[3])
    sizes = (nu, ny, nt, nl, int(static[4]), int(static[5]), int(static[6]),
             int(static[8]), int(static[9]))
    scalars = (static[7], static[10], static[11], static[12], static[13])
    o = N_HEADER
    u_low = static[o : o + nu]
    u_high = static[o + nu : o + 2 * nu]
    d_off = static[o + 2 * nu : o + 3 * nu]
    d_slope = static[o + 3 * nu : o + 4 * nu]
    d_std = static[o + 4 * nu : o + 5 * nu]
    o += 5 * nu
    e_scale = static[o : o + nt]
    noise_std = static[o + nt : o + nt + ny]
    o += nt + ny
    limits = static[o : o + nl]
    nx = int(static[14])
    bounds = static[o + nl : o + nl + nx]
    p = static[o + nl + nx :]
    return (sizes, scalars, u_low, u_high, d_off, d_slope, d_std, e_scale, noise_std,
            limits, bounds, p)


@njit(cache=True)
def _within(x, bounds):
    """Whether ``x`` is finite with ``|x_i| <= bounds_i``."""
    for i in range(x.shape[0]):
        if not abs(x[i]) <= bounds[i]:  # also false for NaN
            return False
    return True


@njit(cache=True)
def _finite(v):
    for e in v:
        if not np.isfinite(e):
            return False
    return True


@njit(cache=True)
def tracking_env_step(kern, x, a, z_block, z_row, k, table, static, fk, fp):
    """One env step in one compiled call (see the module docstring)."""
    (sizes, scalars, u_low, u_high, d_off, d_slope, d_std, e_scale, noise_std, limits, bounds,
     p) = unpack(static)
    nu, ny, nt, nl, nw, code_lost, code_div, n_sub, preview = sizes
    dt, effort, cap, penalty, max_err = scalars
    z = z_block[z_row]
    t = k * dt
    ac = np.empty(nu)
    u = np.empty(nu)
    d = np.empty(nu)
    ud = np.empty(nu)
    for i in range(nu):
        ac[i] = min(max(float(a[i]), -1.0), 1.0)
        u[i] = u_low[i] + 0.5 * (ac[i] + 1.0) * (u_high[i] - u_low[i])
        d[i] = d_off[i] + d_slope[i] * t + d_std[i] * z[i]
        ud[i] = u[i] + d[i]
    xn = kern.step(x, ud, p, fk, fp, dt, n_sub)
    code = 0
    if not _within(xn, bounds):  # left the model's domain: keep the last physical state
        code = code_div
        xn = x.copy()
    else:
        code = kern.status(xn, ud, p, fk, fp, limits)
    nx = x.shape[0]
    w = np.empty(max(nw, 1))
    yt = np.empty(nt)
    C = np.empty((nt, nx))
    kern.track(xn, p, w, yt, C)
    if not _finite(yt):  # no output there (e.g. no crane geometry): the last physical one
        kern.track(x, p, w, yt, C)
    fr = np.empty(nu)
    kern.friction_acting(xn, ud, p, fk, fp, fr)
    ym = np.empty(ny)
    H = np.empty((ny, nx))
    kern.measure(xn, p, ym, H)
    ref = table[k + 1]
    nr = table.shape[1]
    out = np.empty(nx + 3 * nu + nt + nr + ny + 2)
    out[:nx] = xn
    m = nx
    out[m : m + nu] = u
    out[m + nu : m + 2 * nu] = d
    out[m + 2 * nu : m + 3 * nu] = fr
    m += 3 * nu
    cost = 0.0
    err2 = 0.0
    for i in range(nt):
        e = yt[i] - ref[i]
        out[m + i] = e
        err2 += e * e
        s = e / e_scale[i]
        cost += s * s
    for i in range(nu):
        cost += effort * ac[i] * ac[i]
    if code == 0 and code_lost > 0 and err2 > max_err * max_err:
        code = code_lost
    m += nt
    out[m : m + nr] = ref
    m += nr
    obs = np.empty(ny + preview * nr, dtype=np.float32)
    for i in range(ny):
        v = ym[i] + noise_std[i] * z[nu + i]
        out[m + i] = v
        obs[i] = v
    m += ny
    reward = -min(cost, cap)
    if code != 0:
        reward -= penalty
    out[m] = reward
    out[m + 1] = code
    j = ny
    for r in range(k + 1, k + 1 + preview):
        for c in range(nr):
            obs[j] = table[r, c]
            j += 1
    return out, obs
