"""Kernels built for a plant from the kernels it gives: the simulator's RK4 step.

A plant that gives only its ``rhs`` (``dx/dt`` with friction, signature in
:mod:`nmpc_gym.plants.spec`) gets its simulator step from :func:`rk4_step`: a compiled
``step(x, ud, p, fk, fp, dt, n_sub) -> x_next``, classical RK4 over ``dt`` with ``n_sub``
equal substeps, the input ``ud`` held, calling the plant's ``rhs`` four times a substep.

The step is a closure over the plant's ``rhs`` dispatcher (numba inlines it, as it would
a global) and the plant's ``work_size``, compiled with numba's on-disk cache: numba keys a
closure's cache entry by its code and a digest of what it closes over (the ``rhs``
dispatcher, pickled by its identity, and the work size), so the step of each plant has its
own entry and a later process loads it instead of compiling it. That identity is made
deterministic (:func:`nmpc_gym._numba.stable_keys`) before the step is first compiled.
"""

from __future__ import annotations

import hashlib

import numpy as np
from numba import njit
from numba.core.registry import CPUDispatcher

from nmpc_gym._numba import stable_keys
from nmpc_gym.validation import check_int

__all__ = ["rk4_step"]

#: ``(id(rhs), work_size) -> (rhs, step)``: one step per plant dynamics and work size.
_STEPS: dict[tuple[int, int], tuple[CPUDispatcher, CPUDispatcher]] = {}


def rk4_step(rhs, work_size: int) -> CPUDispatcher:
    """The compiled RK4 simulator step of a plant whose dynamics are ``rhs``.

    Parameters
    ----------
    rhs : numba-compiled function
        The plant's ``rhs(x, ud, p, fk, fp, w, f)`` kernel (``f <- dx/dt``, in the units
        of the states per second).
    work_size : int
        Floats of scratch ``w`` the ``rhs`` needs (the spec's ``work_size``); the step
        allocates it (and its stage arrays, ``6 nx + max(work_size, 1)`` floats in all)
        once per call, not per substep.

    Returns
    -------
    numba-compiled function
        ``step(x, ud, p, fk, fp, dt, n_sub) -> x_next``: a new array, the state after
        ``dt`` seconds (``n_sub >= 1`` RK4 substeps of ``dt / n_sub``) with ``ud`` held;
        ``x`` is not changed. The same ``(rhs, work_size)`` gives the same function.
    """
    if not isinstance(rhs, CPUDispatcher):
        raise TypeError(f"rk4_step needs the plant's rhs as a numba-compiled function "
                        f"(numba.njit), got {rhs!r}")
    work_size = check_int("work_size", work_size, minimum=0)
    known = _STEPS.get((id(rhs), work_size))
    if known is not None and known[0] is rhs:
        return known[1]
    nw = max(work_size, 1)

    @njit(cache=True, no_cfunc_wrapper=True)
    def step(x, ud, p, fk, fp, dt, n_sub):
        n = x.shape[0]
        w = np.zeros(nw)
        xc, xs = np.empty(n), np.empty(n)
        k1, k2, k3, k4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        h = dt / n_sub
        for i in range(n):
            xc[i] = x[i]
        for _ in range(n_sub):
            rhs(xc, ud, p, fk, fp, w, k1)
            for i in range(n):
                xs[i] = xc[i] + 0.5 * h * k1[i]
            rhs(xs, ud, p, fk, fp, w, k2)
            for i in range(n):
                xs[i] = xc[i] + 0.5 * h * k2[i]
            rhs(xs, ud, p, fk, fp, w, k3)
            for i in range(n):
                xs[i] = xc[i] + h * k3[i]
            rhs(xs, ud, p, fk, fp, w, k4)
            for i in range(n):
                xc[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        return xc

    stable_keys(rhs)  # the rhs's deterministic identity, before the step's is derived
    digest = hashlib.sha256(
        f"{step.py_func.__code__.co_code.hex()}|{rhs._uuid}|{work_size}".encode()
    ).hexdigest()[:20]
    step._set_uuid(f"nmpc_gym-kernel:{__name__}:rk4_step:{digest}")
    _STEPS[(id(rhs), work_size)] = (rhs, step)
    return step
