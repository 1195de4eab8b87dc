"""The compiled environment step shared by every tracking env.

A step runs as one compiled call, :func:`tracking_env_step` (for a vector env of ``n``
envs, :func:`tracking_env_step_batch`: the same code, per env, in one call), specialised
to the plant by its kernels (``nmpc_gym.plants.spec.PlantKernels``) and friction model: it maps the
action to the input and adds the disturbance, integrates the plant (the spec's ``step``),
checks the new state (``status``), computes error, reward and the noisy measurement and
assembles the observation. ``static`` packs every float constant (layout
:func:`pack_static`); ``z = z_block[z_row]`` holds the step's standard-normal draws,
first ``nu`` disturbance-noise values, then one per measured output (the env draws them
in blocks of steps).

An action with a non-finite entry is refused: nothing is computed and ``out[-1]`` is
``StepCode.REFUSED_ACTION`` (-1; the codes: :mod:`nmpc_gym.envs.status`).
The returned buffer ``out`` holds, in order: the new state (nx), the commanded input
(nu), the disturbance (nu), the friction acting (nu), the tracking error (n_track), the
reference row (n_ref), the measurement (ny), the quadratic cost, the reward and the
termination code.

The observation is ``[y | preview rows k+1 .. k+P | features]``: the feature block (an
env's ``feature_kernel``, :func:`no_features` for none) is written by ``feat(y, table, r0,
mem, a, fstat, obs, j0)`` from the new measurement ``y``, the reference table from row
``r0``, the env's feature memory ``mem`` (updated in place), the action ``a`` and the
feature constants ``fstat`` into ``obs[j0:]``.

Rewards (``reward_mode``): 0, dense and bounded (``0.5 max(0, 1 - |r| / s_max) +
0.5 exp(-|r|^2) - c_u |a|^2 / nu`` with ``r = e / reward_scale``, ``s_max`` in the
``cost_cap`` slot, no termination penalty); 1, the capped cost ``-min(|s|^2 + c_u |a|^2,
cost_cap)`` minus ``termination_penalty`` on a termination, ``s = e / error_scale`` (the
quadratic cost, ``out[-3]``, is ``|s|^2 + c_u |a|^2`` in either mode).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from nmpc_gym.envs.status import StepCode

#: Header of the packed constants: sizes, codes and scalars (then per-input blocks).
HEADER = ("nu", "ny", "n_track", "n_limits", "work_size", "code_lost", "code_diverged",
          "dt", "n_sub", "preview", "effort_weight", "cost_cap", "termination_penalty",
          "max_tracking_error", "nx", "reward_mode", "n_features")
N_HEADER = len(HEADER)
# positions of the header's entries in ``static`` (constants of the compiled code)
_NU, _NY, _NT, _NL, _NW, _CODE_LOST, _CODE_DIV, _DT, _NSUB, _PREVIEW, _EFFORT, _CAP, \
    _PENALTY, _MAX_ERR, _NX, _REWARD_MODE, _NF = range(N_HEADER)
#: The step codes as the compiled code writes and reads them (see
#: :mod:`nmpc_gym.envs.status`): plain numbers, frozen into the machine code.
_RUNNING = int(StepCode.RUNNING)
_REFUSED = float(StepCode.REFUSED_ACTION)


class EnvConstants(NamedTuple):
    """An env's constants of the compiled step, what :func:`pack_static` packs."""

    nu: int
    """Number of inputs."""
    ny: int
    """Number of measured outputs."""
    n_track: int
    """Number of tracked outputs."""
    limits: np.ndarray
    """The plant's ``status`` limits (its own units and order)."""
    work_size: int
    """Floats of the plant's work array."""
    code_lost: int
    """Termination code of a lost reference (0: the env has none)."""
    code_diverged: int
    """Termination code of a numerical divergence."""
    dt: float
    """Sample time [s]."""
    n_sub: int
    """Integration substeps per sample."""
    preview: int
    """Reference rows in the observation."""
    effort_weight: float
    """Weight ``c_u`` of the action effort ``|a|^2`` in cost and reward."""
    cost_cap: float
    """The capped reward's cap (the dense reward's ``s_max``)."""
    termination_penalty: float
    """Reward subtracted on a termination (capped reward)."""
    max_tracking_error: float
    """Tracking error beyond which the reference is lost (0: never)."""
    u_low: np.ndarray
    """Input lower limits, shape (nu,), the plant's input units."""
    u_high: np.ndarray
    """Input upper limits, shape (nu,)."""
    noise_std: np.ndarray
    """Measurement noise standard deviations, shape (ny,), the outputs' units."""
    error_scale: np.ndarray
    """Tracking-error scale of the cost, shape (n_track,), the outputs' units."""
    reward_scale: np.ndarray
    """Tracking-error scale of the dense reward, shape (n_track,)."""
    state_bounds: np.ndarray
    """``|x_i|`` beyond which the state has diverged, shape (nx,)."""
    p: np.ndarray
    """The plant's packed params."""
    reward_mode: int = 0
    """0: dense and bounded reward, 1: capped cost (module docstring)."""
    n_features: int = 0
    """Entries of the observation's feature block."""


def pack_static(c: EnvConstants) -> np.ndarray:
    """The ``static`` array of the constants ``c``: :data:`HEADER`, then u_low (nu),
    u_high (nu), d_offset (nu), d_slope (nu), d_std (nu) (the three disturbance blocks are
    set per episode by :func:`episode_block`), error_scale (n_track), reward_scale
    (n_track; the dense reward's error scale), noise_std (ny), limits (n_limits), the
    state bounds (nx) and the plant parameters."""
    if not isinstance(c, EnvConstants):
        raise TypeError(f"pack_static takes an EnvConstants, got {type(c).__name__}")
    head = [c.nu, c.ny, c.n_track, len(c.limits), c.work_size, c.code_lost, c.code_diverged,
            c.dt, c.n_sub, c.preview, c.effort_weight, c.cost_cap, c.termination_penalty,
            c.max_tracking_error, len(c.state_bounds), c.reward_mode, c.n_features]
    return np.ascontiguousarray(np.concatenate([
        np.asarray(head, dtype=np.float64), c.u_low, c.u_high, np.zeros(3 * c.nu),
        c.error_scale, c.reward_scale, c.noise_std, np.asarray(c.limits, dtype=np.float64),
        np.asarray(c.state_bounds, dtype=np.float64), c.p,
    ]))


def episode_block(nu: int) -> slice:
    """Where the per-episode disturbance (offset, slope, std) sits in ``static``."""
    return slice(N_HEADER + 2 * nu, N_HEADER + 5 * nu)


def scratch_size(nx, nu, ny, n_track, work_size, n_mem) -> int:
    """Floats of the scratch buffer :func:`tracking_env_step` works in: its intermediate
    values (:func:`_scratch_parts`), then a copy of the ``n_mem`` floats of the feature
    memory as it was before the step (:func:`saved_memory`)."""
    return nu + max(work_size, 1) + n_track * (1 + nx) + ny * (1 + nx) + nu + n_mem


def saved_memory(scratch: np.ndarray, n_mem: int) -> np.ndarray:
    """The feature memory (``n_mem`` floats) as the last step found it, which the step
    saved at the end of ``scratch`` before it changed anything: what an env restores
    when the step raised (a model singularity)."""
    return scratch[scratch.shape[0] - n_mem :]


@njit(cache=True)
def _static_offsets(nu, nt, ny):
    """Where the blocks of ``static`` start (the layout of :func:`pack_static`):
    ``(o_ul, o_es, o_rs, o_ns, o_lim)``, u_low (then u_high, d_offset, d_slope, d_std,
    ``nu`` each), error_scale, reward_scale, noise_std and limits (then the state bounds
    and the plant parameters)."""
    o_ul = N_HEADER
    o_es = o_ul + 5 * nu
    o_rs = o_es + nt
    o_ns = o_rs + nt
    return o_ul, o_es, o_rs, o_ns, o_ns + ny


@njit(cache=True)
def _preview_into(obs, j, table, r0, preview):
    """``obs[j:]`` <- the table's rows ``r0 .. r0 + preview - 1``, flattened; returns the
    index after them."""
    for r in range(r0, r0 + preview):
        for c in range(table.shape[1]):
            obs[j] = table[r, c]
            j += 1
    return j


@njit(cache=True, inline="always")
def _scratch_parts(scratch, nu, nw, nt, ny, nx):
    """The parts of the scratch buffer (:func:`scratch_size`): ``ud`` (nu), the plant's
    work array ``w``, ``yt`` (nt), ``C`` (nt, nx), ``ym`` (ny), ``H`` (ny, nx), ``fr``
    (nu), as views."""
    o = nu + max(nw, 1)
    o2 = o + nt * (1 + nx)
    o3 = o2 + ny * (1 + nx)
    return (scratch[0:nu], scratch[nu:o], scratch[o : o + nt],
            scratch[o + nt : o2].reshape((nt, nx)), scratch[o2 : o2 + ny],
            scratch[o2 + ny : o3].reshape((ny, nx)), scratch[o3 : o3 + nu])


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


def out_size(nx, nu, ny, n_track, n_ref) -> int:
    """Floats of the ``out`` buffer of a step (see the module docstring)."""
    return nx + 3 * nu + n_track + n_ref + ny + 3


@njit(cache=True)
def no_features(y, table, r0, mem, a, fstat, obs, j0):
    """The feature kernel of an observation without features (writes nothing)."""
    return


@njit(cache=True)
def tracking_env_step(kern, x, a, z_block, z_row, k, table, static, fk, fp, scratch,
                      feat, mem, fstat):
    """One env step in one compiled call (see the module docstring); ``scratch`` is a
    buffer of :func:`scratch_size` floats for the intermediate values."""
    nu, ny, preview = int(static[_NU]), int(static[_NY]), int(static[_PREVIEW])
    nt, nr, nf = int(static[_NT]), table.shape[1], int(static[_NF])
    out = np.empty(x.shape[0] + 3 * nu + nt + nr + ny + 3)
    obs = np.empty(ny + preview * nr + nf, dtype=np.float32)
    _step_into(kern, x, a, z_block, z_row, k, table, static, fk, fp, scratch, out, obs,
               feat, mem, fstat)
    return out, obs


@njit(cache=True)
def tracking_env_steps_held(kern, x, a, z_block, z_row, k, table, static, fk, fp, scratch,
                            feat, mem, fstat, n, k_end):
    """Up to ``n`` samples of :func:`tracking_env_step` with the action ``a`` held, in one
    call: sample ``i`` uses noise row ``z_row + i`` (the caller makes sure the block and
    the table hold them). Stops after a sample that ends the episode (a nonzero code) or
    reaches step ``k_end``. Returns ``(outs, obs, done)``: the ``out`` row of each sample
    done and the last observation."""
    nu, ny, preview = int(static[_NU]), int(static[_NY]), int(static[_PREVIEW])
    nt, nr, nf = int(static[_NT]), table.shape[1], int(static[_NF])
    nx = x.shape[0]
    outs = np.empty((n, nx + 3 * nu + nt + nr + ny + 3))
    obs = np.empty(ny + preview * nr + nf, dtype=np.float32)
    xc = x.copy()
    done = 0
    for i in range(n):
        _step_into(kern, xc, a, z_block, z_row + i, k + i, table, static, fk, fp, scratch,
                   outs[i], obs, feat, mem, fstat)
        done += 1
        if outs[i, -1] != _RUNNING or k + i + 1 >= k_end:
            break
        for j in range(nx):
            xc[j] = outs[i, j]
    return outs, obs, done


@njit(cache=True)
def step_envs(kern, states, actions, z_blocks, z_rows, ks, tables, statics, fk, fp,
              scratch, active, feat, mems, fstat, outs, obs, done):
    """The steps of the ``active`` envs of :func:`tracking_env_step_batch`, one after the
    other, into the rows of ``outs`` and ``obs``; ``done[i]`` is set once env ``i`` is
    stepped."""
    for i in range(states.shape[0]):
        if active[i]:
            _step_into(kern, states[i], actions[i], z_blocks[i], z_rows[i], ks[i],
                       tables[i], statics[i], fk, fp, scratch[i], outs[i], obs[i], feat,
                       mems[i], fstat)
            done[i] = True


# The twin of step_envs with prange: one Python function compiled by two dispatchers
# (serial and parallel) would share one disk-cache index, keyed by function and signature.
@njit(cache=True, parallel=True)
def step_envs_parallel(kern, states, actions, z_blocks, z_rows, ks, tables, statics, fk,
                       fp, scratch, active, feat, mems, fstat, outs, obs, done):
    """:func:`step_envs` with the envs spread over numba's threads. Each env's step reads
    and writes only its own rows, in the same code, so the results are those of
    :func:`step_envs` bit for bit, whatever the number of threads. An exception in a
    thread (a model singularity) is not raised by numba's parallel loop: that thread's
    remaining envs are left unstepped, with ``done`` false, which the caller checks."""
    for i in prange(states.shape[0]):
        if active[i]:
            _step_into(kern, states[i], actions[i], z_blocks[i], z_rows[i], ks[i],
                       tables[i], statics[i], fk, fp, scratch[i], outs[i], obs[i], feat,
                       mems[i], fstat)
            done[i] = True


@njit(cache=True)
def tracking_env_step_batch(kern, states, actions, z_blocks, z_rows, ks, tables,
                            table_lens, statics, fk, fp, scratch, active, max_steps,
                            feat, mems, fstat, parallel):
    """The steps of ``n`` envs in one compiled call: row ``i`` of every argument is what
    :func:`tracking_env_step` takes for env ``i`` (``tables`` padded to one length, env
    ``i``'s own rows ``table_lens[i]``; ``mems[i]`` its feature memory), stepped by the
    same code (:func:`step_envs`, or :func:`step_envs_parallel` on numba's threads where
    ``parallel``; the steppers are called as globals, not passed in: numba fails to type a
    call of a dispatcher argument whose signatures for another plant came from its disk
    cache); envs with
    ``active[i]`` false are skipped (their rows of the results are undefined).

    Returns ``(fields, obs, rewards, terminated, truncated, bad, spare)``: ``fields``, the
    parts of each env's ``out`` as arrays of their own, one row per env (state, commanded
    input, disturbance, friction, tracking error, reference row, cost and the termination
    code, as :func:`split_out` gives them), then the observation, the reward, ``code != 0``
    and ``k >= max_steps`` (never for ``max_steps <= 0``); ``bad`` is the first active env
    with a non-finite action (then nothing is stepped) or -1; ``spare`` is the fewest
    further steps any active env can take before it needs a new noise block or a longer
    table (0: the next one). Only when every active env has been stepped are ``states``,
    ``z_rows`` and ``ks`` advanced (an exception leaves them as they were)."""
    n = states.shape[0]
    nu, ny, preview = int(statics[0, _NU]), int(statics[0, _NY]), int(statics[0, _PREVIEW])
    nt, nr, nf = int(statics[0, _NT]), tables.shape[2], int(statics[0, _NF])
    nx = states.shape[1]
    outs = np.empty((n, nx + 3 * nu + nt + nr + ny + 3))
    obs = np.empty((n, ny + preview * nr + nf), dtype=np.float32)
    rewards = np.zeros(n)
    terminated = np.zeros(n, dtype=np.bool_)
    truncated = np.zeros(n, dtype=np.bool_)
    spare = 1 << 30
    for i in range(n):
        if active[i]:
            for j in range(actions.shape[1]):
                if not np.isfinite(actions[i, j]):
                    return (split_out(outs, nx, nu, nt, nr), obs, rewards, terminated,
                            truncated, i, 0)
    done = np.zeros(n, dtype=np.bool_)
    if parallel:
        step_envs_parallel(kern, states, actions, z_blocks, z_rows, ks, tables, statics, fk,
                           fp, scratch, active, feat, mems, fstat, outs, obs, done)
    else:
        step_envs(kern, states, actions, z_blocks, z_rows, ks, tables, statics, fk, fp,
                  scratch, active, feat, mems, fstat, outs, obs, done)
    for i in range(n):
        if active[i] and not done[i]:  # the parallel stepper swallowed an exception
            raise ZeroDivisionError("a sub-env's step failed (a model singularity)")
    for i in range(n):
        if not active[i]:
            outs[i, -1] = 0.0
        else:
            out = outs[i]
            for j in range(nx):
                states[i, j] = out[j]
            z_rows[i] += 1
            k = ks[i] + 1
            ks[i] = k
            rewards[i] = out[-2]  # out[-3] is the cost
            terminated[i] = out[-1] != _RUNNING
            truncated[i] = max_steps > 0 and k >= max_steps
            spare = min(spare, z_blocks.shape[1] - z_rows[i],
                        table_lens[i] - (k + preview))
    return split_out(outs, nx, nu, nt, nr), obs, rewards, terminated, truncated, -1, spare


@njit(cache=True)
def tracking_env_reset(kern, x, ud, z, table, static, fk, fp, scratch, feat, mem, fstat):
    """The start of an episode at the state ``x`` in one compiled call: whether ``x`` is
    admissible, its measurement and the first observation. Returns ``(out, obs)``, ``out``
    in the step's layout (see the module docstring): ``x``, a zero input, the disturbance's
    offset (its deterministic part at t = 0, from ``static``), the friction acting at a
    zero input, the tracking error to ``table[0]``, ``table[0]``, the measurement, a zero
    cost and reward and the code: nonzero when ``x`` is not admissible (``status`` with
    the plant's safe input ``ud``, or ``|e|`` beyond ``max_tracking_error``), and then
    only the code and the tracking error are written. ``z`` holds the measurement noise's
    standard-normal draws (one per output; empty: no noise is added); the feature memory
    ``mem`` (zeroed by the caller) is updated as the feature kernel does at a step, with a
    zero action."""
    nu, ny, nt = int(static[_NU]), int(static[_NY]), int(static[_NT])
    nl, nw = int(static[_NL]), int(static[_NW])
    code_lost, preview = int(static[_CODE_LOST]), int(static[_PREVIEW])
    max_err = static[_MAX_ERR]
    nx, nr = x.shape[0], table.shape[1]
    out = np.zeros(nx + 3 * nu + nt + nr + ny + 3)
    obs = np.zeros(ny + preview * nr + int(static[_NF]), dtype=np.float32)
    o_ul, _, _, o_ns, o_lim = _static_offsets(nu, nt, ny)
    limits = static[o_lim : o_lim + nl]
    p = static[o_lim + nl + nx :]
    _, w, yt, C, ym, H, fr = _scratch_parts(scratch, nu, nw, nt, ny, nx)
    code = kern.status(x, ud, p, fk, fp, limits)
    kern.track(x, p, w, yt, C)
    m = nx + 3 * nu
    err2 = 0.0
    for i in range(nt):
        e = yt[i] - table[0, i]
        out[m + i] = e
        err2 += e * e
    if code == _RUNNING and code_lost > 0 and np.sqrt(err2) > max_err:
        code = code_lost
    out[-1] = code
    if code != _RUNNING:
        return out, obs
    for j in range(nx):
        out[j] = x[j]
    u0 = np.zeros(nu)
    for i in range(nu):
        out[nx + nu + i] = static[o_ul + 2 * nu + i]
    kern.friction_acting(x, u0, p, fk, fp, fr)
    for i in range(nu):
        out[nx + 2 * nu + i] = fr[i]
    m += nt
    for c in range(nr):
        out[m + c] = table[0, c]
    m += nr
    kern.measure(x, p, ym, H)
    for i in range(ny):
        v = ym[i] + static[o_ns + i] * z[i] if z.shape[0] > 0 else ym[i]
        ym[i] = v
        out[m + i] = v
        obs[i] = v
    j = _preview_into(obs, ny, table, 0, preview)
    feat(ym, table, 0, mem, u0, fstat, obs, j)
    return out, obs


@njit(cache=True)
def _columns(outs, j0, m):
    """Columns ``j0 .. j0 + m - 1`` of ``outs`` as a C-contiguous array of their own."""
    part = np.empty((outs.shape[0], m))
    for i in range(outs.shape[0]):
        for j in range(m):
            part[i, j] = outs[i, j0 + j]
    return part


@njit(cache=True)
def split_out(outs, nx, nu, nt, nr):
    """The ``out`` rows of ``n`` steps (see the module docstring) as ``(state, input,
    disturbance, friction, tracking_error, reference, cost, code)``: arrays of their own,
    one row per step (``code`` int64)."""
    n = outs.shape[0]
    cost = np.empty(n)
    code = np.empty(n, dtype=np.int64)
    for i in range(n):
        cost[i] = outs[i, -3]
        code[i] = int(outs[i, -1])
    o = nx + 3 * nu
    return (_columns(outs, 0, nx), _columns(outs, nx, nu), _columns(outs, nx + nu, nu),
            _columns(outs, nx + 2 * nu, nu), _columns(outs, o, nt),
            _columns(outs, o + nt, nr), cost, code)


@njit(cache=True)
def _step_into(kern, x, a, z_block, z_row, k, table, static, fk, fp, scratch, out, obs,
               feat, mem, fstat):
    """The body of :func:`tracking_env_step`, writing into ``out`` and ``obs``.

    The per-input and per-output constants are read from ``static`` by offset (the
    layout of :func:`pack_static`) rather than through array views: a view costs two
    atomic reference-count updates, a noticeable part of a step this short."""
    nu, ny, nt = int(static[_NU]), int(static[_NY]), int(static[_NT])
    nl, nw = int(static[_NL]), int(static[_NW])
    code_lost, code_div = int(static[_CODE_LOST]), int(static[_CODE_DIV])
    dt, n_sub, preview = static[_DT], int(static[_NSUB]), int(static[_PREVIEW])
    effort, cap = static[_EFFORT], static[_CAP]
    penalty, max_err = static[_PENALTY], static[_MAX_ERR]
    reward_mode = int(static[_REWARD_MODE])
    nx = x.shape[0]
    o_ul, o_es, o_rs, o_ns, o_lim = _static_offsets(nu, nt, ny)
    limits = static[o_lim : o_lim + nl]
    bounds = static[o_lim + nl : o_lim + nl + nx]
    p = static[o_lim + nl + nx :]
    ud, w, yt, C, ym, H, fr = _scratch_parts(scratch, nu, nw, nt, ny, nx)
    o_mem = scratch.shape[0] - mem.shape[0]  # the memory before the step (saved_memory)
    for i in range(mem.shape[0]):
        scratch[o_mem + i] = mem[i]
    ref = table[k + 1]
    nr = table.shape[1]
    for i in range(nu):
        if not np.isfinite(a[i]):  # refused: the caller raises (code -1, nothing stepped)
            out[-1] = _REFUSED
            return
    z = z_block[z_row]
    t = k * dt
    effort_sum = 0.0
    for i in range(nu):
        ac = min(max(float(a[i]), -1.0), 1.0)
        lo, hi = static[o_ul + i], static[o_ul + nu + i]
        u = lo + 0.5 * (ac + 1.0) * (hi - lo)
        d = static[o_ul + 2 * nu + i] + static[o_ul + 3 * nu + i] * t \
            + static[o_ul + 4 * nu + i] * z[i]
        out[nx + i] = u
        out[nx + nu + i] = d
        ud[i] = u + d
        effort_sum += ac * ac
    xn = kern.step(x, ud, p, fk, fp, dt, n_sub)
    diverged = not _within(xn, bounds)
    if diverged:  # left the model's domain: keep the last physical state
        xn = x.copy()
    code = kern.observe(kern, xn, ud, p, fk, fp, limits, w, yt, C, ym, H, fr)
    if diverged:
        code = code_div
    if not _finite(yt):  # no output there (e.g. no crane geometry): the last physical one
        kern.track(x, p, w, yt, C)
    for i in range(nx):  # (a loop: a slice assignment compiles numba's shape-error message)
        out[i] = xn[i]
    m = nx + 2 * nu
    for i in range(nu):
        out[m + i] = fr[i]
    m += nu
    err2 = 0.0
    s2 = 0.0
    r2 = 0.0
    for i in range(nt):
        e = yt[i] - ref[i]
        out[m + i] = e
        err2 += e * e
        s = e / static[o_es + i]
        s2 += s * s
        s = e / static[o_rs + i]
        r2 += s * s
    if code == _RUNNING and code_lost > 0 and err2 > max_err * max_err:
        code = code_lost
    m += nt
    for c in range(nr):
        out[m + c] = ref[c]
    m += nr
    for i in range(ny):
        v = ym[i] + static[o_ns + i] * z[nu + i]
        ym[i] = v
        out[m + i] = v
        obs[i] = v
    m += ny
    cost = s2 + effort * effort_sum
    if reward_mode == 0:
        reward = 0.5 * max(0.0, 1.0 - np.sqrt(r2) / cap) + 0.5 * np.exp(-r2) \
            - effort * effort_sum / nu
    else:
        reward = -min(cost, cap)
        if code != _RUNNING:
            reward -= penalty
    out[m] = cost
    out[m + 1] = reward
    out[m + 2] = code
    j = _preview_into(obs, ny, table, k + 1, preview)
    feat(ym, table, k + 1, mem, a, fstat, obs, j)
