"""Compiled pieces of one environment step shared by the three envs.

A step runs as one compiled call per env (``<plant>_env_step`` in each env module):
:func:`begin_step` maps the action to the input and adds the disturbance, the plant
kernel integrates, and :func:`finish_step` computes error, reward, the noisy measurement
and the observation. To keep the call cheap the kernel takes few arguments
``(x, a, z_block, z_row, k, table, static, fp)``: ``static`` packs every float constant, in order
``cfg`` (:data:`CFG_FIELDS`, per episode), ``dt``, ``n_sub``, ``preview``, the measurement
noise std (ny), the plant limits (n_limits) and the plant parameters (see
:func:`unpack`); ``fp`` is the friction array; ``z = z_block[z_row]`` holds the step's
standard-normal draws, first the two disturbance-noise values, then one per measured
output (the env draws them in blocks of steps).

The returned buffer ``out`` holds, in order: the new state (nx), the commanded input (2),
the disturbance (2), the friction acting (2), the tracking error (2), the reference row
(n_ref), the measurement (ny), the reward and the termination code.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Layout of the ``cfg`` vector (each name one float, ``*_1``/``*_2`` per input).
CFG_FIELDS = (
    "u_low_1", "u_low_2", "u_high_1", "u_high_2",
    "d_offset_1", "d_offset_2", "d_slope_1", "d_slope_2", "d_std_1", "d_std_2",
    "e_scale_1", "e_scale_2", "effort_weight", "cost_cap", "termination_penalty",
)
N_CFG = len(CFG_FIELDS)


@njit(cache=True)
def unpack(static, ny, n_limits):
    """Views (cfg, dt, n_sub, preview, noise_std, limits, p) of the packed constants."""
    o = N_CFG
    cfg = static[:o]
    dt = static[o]
    n_sub = int(static[o + 1])
    preview = int(static[o + 2])
    o += 3
    noise_std = static[o : o + ny]
    o += ny
    limits = static[o : o + n_limits]
    return cfg, dt, n_sub, preview, noise_std, limits, static[o + n_limits :]


@njit(cache=True)
def begin_step(a, z, t, cfg):
    """Clipped action, commanded input u, disturbance d and applied input u + d."""
    ac = np.empty(2)
    u = np.empty(2)
    d = np.empty(2)
    ua = np.empty(2)
    for i in range(2):
        ac[i] = min(max(float(a[i]), -1.0), 1.0)
        lo = cfg[i]
        hi = cfg[2 + i]
        u[i] = lo + 0.5 * (ac[i] + 1.0) * (hi - lo)
        d[i] = cfg[4 + i] + cfg[6 + i] * t + cfg[8 + i] * z[i]
        ua[i] = u[i] + d[i]
    return ac, u, d, ua


@njit(cache=True)
def finish_step(x, u, d, fr, tracked, y, code, ac, z, k, cfg, noise_std, table, preview):
    """Assemble ``out`` (see the module docstring) and the float32 observation."""
    nx = x.shape[0]
    ny = y.shape[0]
    nr = table.shape[1]
    ref = table[k + 1]
    out = np.empty(nx + 8 + nr + ny + 2)
    out[:nx] = x
    o = nx
    cost = 0.0
    for i in range(2):
        out[o + i] = u[i]
        out[o + 2 + i] = d[i]
        out[o + 4 + i] = fr[i]
        e = tracked[i] - ref[i]
        out[o + 6 + i] = e
        s = e / cfg[10 + i]
        cost += s * s + cfg[12] * ac[i] * ac[i]
    o += 8
    out[o : o + nr] = ref
    o += nr
    obs = np.empty(ny + preview * nr, dtype=np.float32)
    for i in range(ny):
        ym = y[i] + noise_std[i] * z[2 + i]
        out[o + i] = ym
        obs[i] = ym
    o += ny
    reward = -min(cost, cfg[13])
    if code != 0:
        reward -= cfg[14]
    out[o] = reward
    out[o + 1] = code
    m = ny
    for r in range(k + 1, k + 1 + preview):
        for c in range(nr):
            obs[m] = table[r, c]
            m += 1
    return out, obs


@njit(cache=True)
def all_finite(x):
    for v in x:
        if not np.isfinite(v):
            return False
    return True
