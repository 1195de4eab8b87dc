"""The NMPC's per-sample work for a batch of envs in one compiled call, on numba's threads.

:meth:`NMPCPolicy.predict <nmpc_gym.agents.nmpc.NMPCPolicy.predict>` on a batch of
``n > 1`` observations hands the rows whose compiled path applies (an EKF that has been
started, no estimated parameters, a compiled initial approximation, no time budget) to
:func:`batched_control`: a ``numba.prange`` loop over the rows that runs, per row, the
same compiled :func:`~nmpc_gym.agents.control_step.control_setup` (EKF step and OCP
set-up) and :func:`~nmpc_gym.agents.solver.solve_ocp` (the solve) a single-env call runs,
with the same argument types, so the same specialisations and the same numbers. What
stays in Python runs per row afterwards as for a single env (the EKF's bookkeeping
:meth:`~nmpc_gym.agents.estimation.PlantEstimator.take_step`, the fallback checks, the
statistics), as do the rows that need the Python path (an episode start, a filter
restarted, a fallback set-up).

The rows' data travel stacked: one array per quantity with the row first (estimates,
covariances, noise, inputs, measurements, reference rows, previous solutions); what all
rows share (the plant's kernels, the prediction model, the weights, bounds and options)
is passed once. The records the per-row kernels take are built inside the loop from the
rows' views, so their numba types are those of a single-env call. Plant kernels passed as
arguments (``numba`` dispatcher types inside records) work with ``parallel=True``; the
kernel is compiled once per plant (and friction model type), lazily, at the first batch
(:class:`BatchedControl`).

An exception raised inside a ``prange`` body does not reach the caller (numba's parallel
regions drop it), so each row sets its ``done`` flag last: a row whose flag is not set
(e.g. a solve that hit a division by zero exactly) is redone by the single-env path,
which raises and handles the error as usual. The compiled call changes nothing the rows'
Python state holds (its scratch arrays are its own), so redoing a row gives that row's
single-env result.
"""

from __future__ import annotations

import functools
import hashlib
import time

import numba
import numpy as np
from numba import njit, prange
from numba.core.registry import CPUDispatcher

from nmpc_gym._numba import _code_digest, bind
from nmpc_gym.agents.control_step import control_setup
from nmpc_gym.agents.ocp_model import OCPPlant
from nmpc_gym.agents.records import (
    FilterSettings,
    FilterState,
    FilterWork,
    SetupInputs,
    Tracking,
)
from nmpc_gym.agents.solver import solve_ocp
from nmpc_gym.agents.status import SetupOutcome

__all__ = ["BatchResult", "BatchedControl", "batched_kernel"]

_READY = int(SetupOutcome.READY)


def callees_digest(*roots) -> str:
    """A digest of the code, the compile options and the constant globals of the compiled
    functions ``roots`` and of every compiled function they reach through their globals.

    numba's disk cache keys a function's entries by its own source file only, not by the
    functions it calls: a cached batched kernel would keep the solver and the set-up it
    was compiled with after their modules change. The kernel holds this digest in its
    closure, which numba's cache key covers, so a change anywhere below it compiles it
    anew."""
    h = hashlib.sha256()
    seen: set[int] = set()
    todo = list(roots)
    while todo:
        d = todo.pop()
        if id(d) in seen or not isinstance(d, CPUDispatcher):
            continue
        seen.add(id(d))
        fn = d.py_func
        h.update(f"{fn.__module__}:{fn.__qualname__}".encode())
        for key, value in sorted(d.targetoptions.items(), key=lambda kv: kv[0]):
            if isinstance(value, (set, frozenset)):  # (a set's order varies per process)
                value = sorted(map(repr, value))
            h.update(f"{key}={value!r}".encode())
        _code_digest(fn.__code__, h)
        for name in sorted(fn.__code__.co_names):
            value = fn.__globals__.get(name)
            if isinstance(value, CPUDispatcher):
                todo.append(value)
            elif isinstance(value, (set, frozenset)):
                h.update(f"{name}={sorted(map(repr, value))}".encode())
            elif isinstance(value, (int, float, bool, str, tuple)):
                h.update(f"{name}={value!r}".encode())
    return h.hexdigest()[:20]


@functools.cache
def batched_kernel(x_slots: tuple, u_slots: tuple, y_slots: tuple):
    """The batched kernel (:func:`batched_control`) of plants with these slot tuples
    (:class:`~nmpc_gym.agents.ocp_model.OCPPlant`'s ``x_slots``, ``u_slots``,
    ``y_slots``: tuples of ``nx``, ``nu``, ``ny`` zeros), made once per dimensions.

    The solver's plant record holds the slot tuples, whose length is part of its numba
    type; numba's parallel loop cannot take a tuple of integers as an argument (its
    gufunc wrapper refuses it), so the kernel takes the record's other fields and builds
    the record inside the loop with the slots as constants of the compiled code (this
    function's closure; numba's disk cache keys a closure's entries by its values too,
    and so by :func:`callees_digest` of the per-row kernels)."""
    digest = callees_digest(control_setup, solve_ocp)

    @njit(parallel=True, cache=True)
    def batched_control(init_kernel, fmodel, Z, P, Ulast, Y, flo, fhi, Q, R, threshold, force,
                        W, YM, HX, H, rows, init_idx, ty, sx, tx, U_prev, has_prev, ramp,
                        deviation, compensate, model, bounds, rhs, rhs_jac, track, penalty,
                        work_size, n_penalty, wts, opts):
        """EKF step, OCP set-up and solve of ``n`` rows (the first axis of the stacked
        arrays), in parallel over the rows.

        Per row ``i``: the EKF's state ``Z[i]`` (nz,), ``P[i]`` (nz, nz), the input applied
        last ``Ulast[i]`` (nu,) and the measurement ``Y[i]`` (m,), its noise ``Q[i]``,
        ``R[i]``, gate ``threshold[i]`` and ``force[i]``, its scratch ``W[i]``, ``YM[i]``,
        ``HX[i]``, ``H[i]`` (:class:`~nmpc_gym.agents.records.FilterWork`'s fields), the
        reference rows ``rows[i]`` (N + 1, n_ref) and the previous solution ``U_prev[i]``
        (N, nu, where ``has_prev[i]``). Shared: the plant's initial approximation kernel,
        the filter's model (:class:`~nmpc_gym.agents.records.FilterModel`) and box
        ``flo``/``fhi``, the column indices, ``ramp`` [s], the set-up's flags, the prediction
        model, the input bounds, the solver's plant record's kernels and sizes (``rhs``,
        ``rhs_jac``, ``track``, ``penalty``, ``work_size``, ``n_penalty``), the weights and
        the options (the arguments of :func:`control_setup` and :func:`solve_ocp`).

        Returns the stacked per-row results: the EKF steps' fields (``finite, code, nis,
        z_pred, P_pred, z_new, P_new, innovation, H``), the set-up outcomes and ``x0, D, Ur,
        U0, Yd, Xd, Ur_cost``, whether the row was solved (a ready set-up with a finite
        initial approximation and warm start) and the solves' ``U, status, iterations, cost,
        gradient_norm``, and ``done`` (false: the row raised, see the module docstring).
        """
        callees = digest  # noqa: F841 (in the closure: the disk cache's key covers it)
        n, nz = Z.shape
        m = Y.shape[1]
        nu = Ulast.shape[1]
        N = ramp.shape[0]
        nx = fmodel.nx
        ny = ty.shape[0]
        finite = np.zeros(n, dtype=np.bool_)
        code = np.zeros(n, dtype=np.int64)
        nis = np.zeros(n)
        Zp, Zn = np.empty((n, nz)), np.empty((n, nz))
        Pp, Pn = np.empty((n, nz, nz)), np.empty((n, nz, nz))
        V, Hm = np.empty((n, m)), np.empty((n, m, nz))
        outcome = np.zeros(n, dtype=np.int64)
        X0, Dd = np.empty((n, nx)), np.empty((n, N, nu))
        Ur, U0, Urc = np.empty((n, N, nu)), np.empty((n, N, nu)), np.empty((n, N, nu))
        Yd, Xd = np.empty((n, N + 1, ny)), np.empty((n, N + 1, nx))
        solved = np.zeros(n, dtype=np.bool_)
        U = np.empty((n, N, nu))
        status = np.zeros(n, dtype=np.int64)
        iters = np.zeros(n, dtype=np.int64)
        cost = np.zeros(n)
        gnorm = np.zeros(n)
        done = np.zeros(n, dtype=np.bool_)
        for i in prange(n):
            inputs = SetupInputs(rows[i], init_idx, ty, sx, tx, U_prev[i], has_prev[i], ramp,
                                 deviation, compensate)
            out = control_setup(init_kernel, fmodel, FilterState(Z[i], P[i]), Ulast[i], Y[i],
                                FilterSettings(flo, fhi, Q[i], R[i], threshold[i], force[i]),
                                FilterWork(W[i], YM[i], HX[i], H[i]), inputs, model, bounds)
            st = out[0]
            finite[i] = st[0]
            code[i] = st[1]
            nis[i] = st[2]
            Zp[i] = st[3]
            Pp[i] = st[4]
            Zn[i] = st[5]
            Pn[i] = st[6]
            V[i] = st[7]
            Hm[i] = st[8]
            outcome[i] = out[1]
            x0, D, ur, u0, yd, xd, urc = out[2], out[3], out[4], out[5], out[6], out[7], out[8]
            ok = out[1] == _READY
            if ok:  # what the single-env path checks before it solves: Ur and U0 finite
                for a in range(N):
                    for b in range(nu):
                        if not (np.isfinite(ur[a, b]) and np.isfinite(u0[a, b])):
                            ok = False
            if ok:
                plant = OCPPlant(rhs, rhs_jac, track, penalty, work_size, n_penalty, x_slots,
                                 u_slots, y_slots)
                sol = solve_ocp(plant, x0, u0, D, model, Tracking(yd, xd, urc), wts, bounds,
                                opts)
                U[i] = sol[0]
                status[i] = sol[1]
                iters[i] = sol[2]
                cost[i] = sol[3]
                gnorm[i] = sol[4]
                solved[i] = True
            X0[i] = x0
            Dd[i] = D
            Ur[i] = ur
            U0[i] = u0
            Yd[i] = yd
            Xd[i] = xd
            Urc[i] = urc
            done[i] = True  # last: a row that raised keeps False
        return (finite, code, nis, Zp, Pp, Zn, Pn, V, Hm, outcome, X0, Dd, Ur, U0, Yd, Xd, Urc,
                solved, U, status, iters, cost, gnorm, done)

    return batched_control


class BatchResult:
    """The results of one :class:`BatchedControl` call, per row of the call (the row's
    position in ``rows`` passed to the call, not the env's index).

    ``wall_time`` is the compiled call's wall time [s]; ``solve_time`` that time shared
    equally among the rows solved (what ``last_stats[i]["solve_time"]`` reports for them:
    the rows ran together, their separate times are not measured)."""

    __slots__ = ("_r", "n_solved", "solve_time", "wall_time")

    def __init__(self, r: tuple, wall_time: float):
        self._r = r
        self.wall_time = wall_time
        self.n_solved = int(r[17].sum())
        self.solve_time = wall_time / max(self.n_solved, 1)

    def done(self, k: int) -> bool:
        """Whether row ``k`` ran to its end (false: redo it on the single-env path)."""
        return bool(self._r[23][k])

    def step(self, k: int) -> tuple:
        """Row ``k``'s EKF step, the fields of a
        :class:`~nmpc_gym.agents.records.FusedStep`."""
        r = self._r
        return (bool(r[0][k]), int(r[1][k]), float(r[2][k]), r[3][k], r[4][k], r[5][k],
                r[6][k], r[7][k], r[8][k])

    def outcome(self, k: int) -> int:
        """Row ``k``'s :class:`~nmpc_gym.agents.status.SetupOutcome`."""
        return int(self._r[9][k])

    def setup(self, k: int) -> tuple:
        """Row ``k``'s ``(x0, D, Ur, U0, Yd, Xd, Ur_cost)``."""
        r = self._r
        return r[10][k], r[11][k], r[12][k], r[13][k], r[14][k], r[15][k], r[16][k]

    def solution(self, k: int) -> tuple | None:
        """Row ``k``'s ``(U, status, iterations, cost, gradient_norm, solve_time)``, or
        None where it was not solved."""
        r = self._r
        if not r[17][k]:
            return None
        return (r[18][k], int(r[19][k]), int(r[20][k]), float(r[21][k]), float(r[22][k]),
                self.solve_time)


class BatchedControl:
    """The batched kernel of one policy: its scratch arrays and the compiled entry point,
    specialised (and compiled, with a notice, where numba's cache lacks it) at the first
    call. Not pickled with the policy (the policy drops it).

    :param label: the plant's name, for the compile notice.
    """

    def __init__(self, label: str):
        self.label = label
        self._fn = None
        self._scratch: tuple | None = None

    def _work(self, n: int, fw) -> tuple:
        """Stacked scratch for ``n`` rows shaped like the filter's work record ``fw``
        (zeros: the augmented Jacobian's columns outside the plant's stay zero)."""
        s = self._scratch
        if s is None or s[0].shape[0] < n or s[0].shape[1:] != fw.w.shape \
                or s[3].shape[1:] != fw.H.shape:
            s = self._scratch = tuple(np.zeros((n, *a.shape)) for a in
                                      (fw.w, fw.ym, fw.Hx, fw.H))
        return tuple(a[:n] for a in s)

    def __call__(self, init_kernel, eargs: list[tuple], rows: list[np.ndarray],
                 U_prev: list[np.ndarray | None], idx: tuple, ramp: np.ndarray,
                 deviation: bool, compensate: bool, model, bounds, plant, wts,
                 opts, threads: int | None = None) -> BatchResult:
        """Run the rows: ``eargs[k]`` the EKF's fused-step arguments of row ``k``
        (:meth:`~nmpc_gym.agents.estimation.PlantEstimator.fused_args`, all with the same
        filter model), ``rows[k]`` its reference rows (N + 1, n_ref), ``U_prev[k]`` its
        previous solution (None: none); ``idx`` the column indices ``(init_idx, ty, sx,
        tx)``; the rest as :func:`batched_control` takes them. ``threads``: numba's
        threads for the call (None: numba's current count)."""
        n = len(eargs)
        fm = eargs[0][0]
        fset0 = eargs[0][4]
        Z = np.stack([a[1].z for a in eargs])
        P = np.stack([a[1].P for a in eargs])
        Ul = np.stack([a[2] for a in eargs])
        Y = np.stack([a[3] for a in eargs])
        Q = np.stack([a[4].Q for a in eargs])
        R = np.stack([a[4].R for a in eargs])
        thr = np.array([a[4].threshold for a in eargs], dtype=np.float64)
        force = np.array([a[4].force for a in eargs], dtype=np.bool_)
        W, YM, HX, H = self._work(n, eargs[0][5])
        Rows = np.stack(rows)
        has = np.array([u is not None for u in U_prev], dtype=np.bool_)
        Up = np.zeros((n, ramp.shape[0], Ul.shape[1]))
        for k, u in enumerate(U_prev):
            if u is not None:
                Up[k] = u
        args = (init_kernel, fm, Z, P, Ul, Y, fset0.lo, fset0.hi, Q, R, thr, force,
                W, YM, HX, H, Rows, *idx, Up, has, ramp, bool(deviation), bool(compensate),
                model, bounds, plant.rhs, plant.rhs_jac, plant.track, plant.penalty,
                int(plant.work_size), int(plant.n_penalty), wts, opts)
        fn = self._fn
        if fn is None:  # specialised to the plant, compiled at the first batch
            kernel = batched_kernel(plant.x_slots, plant.u_slots, plant.y_slots)
            fn = self._fn = bind(kernel, *args, label=f"{self.label} (batched predict)")
        if threads is not None and (isinstance(threads, bool) or not isinstance(
                threads, (int, np.integer)) or threads < 1):
            raise ValueError(f"batch_threads must be None or an int >= 1, got {threads!r}")
        before = numba.get_num_threads()
        threads = before if threads is None else min(int(threads), numba.config.NUMBA_NUM_THREADS)
        t0 = time.perf_counter()
        if threads == before:
            r = fn(*args)
        else:
            numba.set_num_threads(threads)
            try:
                r = fn(*args)
            finally:
                numba.set_num_threads(before)
        return BatchResult(r, time.perf_counter() - t0)
