"""Numerical helpers for the tests (independent of the package)."""

import numpy as np


def central_difference_jacobian(fun, x, eps=1e-6):
    """d fun / d x by central differences with a relative step."""
    x = np.asarray(x, dtype=np.float64)
    f0 = np.asarray(fun(x))
    J = np.empty((f0.size, x.size))
    for j in range(x.size):
        h = eps * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (np.asarray(fun(xp)) - np.asarray(fun(xm))) / (2 * h)
    return J
