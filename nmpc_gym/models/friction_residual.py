"""A learned residual of a friction model: a small tanh network per joint, in torch.

The controllers' friction model is the paper's linear one (eq. 17); a plant's friction may
have another shape. :class:`FrictionResidualNet` is the correction learned from data, per
joint ``j`` with ``H`` hidden units::

    r_j(v) = sum_k a_jk (tanh(w_jk v / s_j + c_jk) - tanh(c_jk))

(``s_j`` a fixed velocity scale, so that the weights start at order one). ``r(0) = 0``
by construction: friction vanishes at rest (the plants' smooth friction laws do), and a
constant is the EKF's disturbance estimate's to carry, not the model's. The controller's
model becomes ``h(v) = h_linear(v) + r(v)``: :meth:`FrictionResidualNet.export` writes it
as a :class:`~nmpc_gym.models.friction.ResidualFriction` (weights as float64 arrays, no
torch), which the compiled NMPC and EKF evaluate with its exact derivative ``dh/dv``
(:func:`~nmpc_gym.models.friction.residual_joint_friction`).

:func:`fit_friction_residual` fits it to samples ``(v, r)`` (velocities and the torque the
linear model misses) by full-batch L-BFGS on a weight-decayed mean squared error, with a
held-out share of the samples for reporting; a fit can start from a previous network
(``init``, the rounds of :mod:`nmpc_gym.training.learned_model`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from nmpc_gym.models.friction import LinearFrictionParams, ResidualFriction
from nmpc_gym.validation import check_int, check_number

__all__ = ["FrictionResidualNet", "ResidualFit", "fit_friction_residual"]


class FrictionResidualNet(nn.Module):
    """``r(v)`` per joint (module docstring), float64.

    :param n_joints: joints (one network each).
    :param hidden: tanh units per joint ``H`` (>= 1).
    :param velocity_scale: ``s_j`` per joint (> 0; e.g. the data's velocity std).
    :param seed: initialisation seed.
    """

    def __init__(self, n_joints: int, hidden: int = 8, velocity_scale=1.0, seed: int = 0):
        super().__init__()
        n = check_int("n_joints", n_joints, minimum=1)
        H = check_int("hidden", hidden, minimum=1)
        scale = np.broadcast_to(np.asarray(velocity_scale, dtype=np.float64), (n,)).copy()
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ValueError(f"velocity_scale must be > 0 per joint, got {scale}")
        g = torch.Generator().manual_seed(check_int("seed", seed, minimum=0))
        self.register_buffer("scale", torch.as_tensor(scale))
        # units spread over the data's range: offsets across [-2, 2], unit input slopes
        self.w = nn.Parameter(1.0 + 0.5 * torch.randn(n, H, generator=g, dtype=torch.float64))
        self.c = nn.Parameter(torch.linspace(-2.0, 2.0, H, dtype=torch.float64).repeat(n, 1)
                              * torch.sign(self.w.detach()))
        self.a = nn.Parameter(0.01 * torch.randn(n, H, generator=g, dtype=torch.float64))

    @property
    def n_joints(self) -> int:
        return int(self.w.shape[0])

    @property
    def hidden(self) -> int:
        return int(self.w.shape[1])

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        """``r(v)``: ``v`` shape (N, n_joints) -> (N, n_joints)."""
        z = v[..., :, None] / self.scale[:, None] * self.w + self.c
        return (self.a * (torch.tanh(z) - torch.tanh(self.c))).sum(-1)

    def export(self, base: LinearFrictionParams, velocity_range=None) -> ResidualFriction:
        """The controller's model ``base + r`` for the compiled kernels (no torch);
        ``velocity_range``: ``(low, high)`` per joint, the range of the data the network
        was fitted on (outside it the network is held at the edge; default: no clip)."""
        if not isinstance(base, LinearFrictionParams):
            raise TypeError(f"base must be LinearFrictionParams, got {type(base).__name__}")
        if base.n_joints != self.n_joints:
            raise ValueError(f"base has {base.n_joints} joints, the network {self.n_joints}")
        with torch.no_grad():
            w = (self.w / self.scale[:, None]).numpy().copy()
            bias = -(self.a * torch.tanh(self.c)).sum(-1)
            lo, hi = ((), ()) if velocity_range is None else velocity_range
            return ResidualFriction(base, weights=w, offsets=self.c.numpy().copy(),
                                    amplitudes=self.a.numpy().copy(), bias=bias.numpy().copy(),
                                    velocity_low=lo, velocity_high=hi)

    @classmethod
    def from_exported(cls, model: ResidualFriction, velocity_scale=1.0) -> FrictionResidualNet:
        """The network of an exported model (its exponential and quadratic terms must be 0:
        those are a plant's, not a learned residual's)."""
        if not isinstance(model, ResidualFriction):
            raise TypeError(f"model must be ResidualFriction, got {type(model).__name__}")
        if model.n_hidden < 1:
            raise ValueError("the model has no residual network (H = 0)")
        if np.any(model.exp_level != 0) or np.any(model.quadratic != 0):
            raise ValueError("the model has exponential or quadratic terms: not a learned "
                             "residual network")
        rest = model.bias + (model.amplitudes * np.tanh(model.offsets)).sum(-1)
        if np.any(np.abs(rest) > 1e-9 * (1.0 + np.abs(model.bias))):
            raise ValueError("the model's residual is not zero at v = 0: not a network of "
                             "FrictionResidualNet")
        net = cls(model.n_joints, model.n_hidden, velocity_scale)
        with torch.no_grad():
            net.w.copy_(torch.tensor(np.array(model.weights)) * net.scale[:, None])
            net.c.copy_(torch.tensor(np.array(model.offsets)))
            net.a.copy_(torch.tensor(np.array(model.amplitudes)))
        return net


@dataclass(frozen=True)
class ResidualFit:
    """A fitted residual: the network, its training and held-out RMS errors per joint
    [torque units] and the RMS of the targets (what the residual explains)."""

    net: FrictionResidualNet
    train_rmse: tuple[float, ...]
    validation_rmse: tuple[float, ...]
    target_rms: tuple[float, ...]
    samples: int


def _samples(name: str, value, n: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] < 10 or (n is not None and arr.shape != (n[0], n[1])):
        want = "(N >= 10, n_joints)" if n is None else f"{n}"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def fit_friction_residual(velocities, targets, *, hidden: int = 8, weight_decay: float = 1e-4,
                          iterations: int = 300, validation: float = 0.2, seed: int = 0,
                          init: FrictionResidualNet | None = None, groups=None, times=None
                          ) -> ResidualFit:
    """Fit ``r(v)`` to the samples: ``velocities`` and ``targets`` shape (N, n_joints).

    Targets are standardised per joint for the fit (the error of each joint counts
    relative to its spread); ``weight_decay`` is on the output weights ``a``;
    ``validation`` (in [0, 0.9)) the share of samples held out (a seeded random split),
    reported but not used to stop. ``init``: start from this network (its velocity scale
    kept), else a new one with the data's velocity std as scale.

    ``groups`` (int per sample, e.g. the episode) and ``times`` (float per sample [s]):
    the targets of group ``g`` also hold an unknown offset and drift ``e_g + f_g t`` (an
    episode's input disturbance), fitted beside the network and not part of it; the
    reported errors are those with them removed.
    """
    V = _samples("velocities", velocities)
    R = _samples("targets", targets, V.shape)
    G = T = None
    if (groups is None) != (times is None):
        raise ValueError("give groups and times together (or neither)")
    if groups is not None:
        G = np.asarray(groups)
        T = np.asarray(times, dtype=np.float64)
        if G.shape != (V.shape[0],) or T.shape != (V.shape[0],) or \
                not np.issubdtype(G.dtype, np.integer) or not np.all(np.isfinite(T)):
            raise ValueError(f"groups (ints) and times (finite) need one entry per sample "
                             f"({V.shape[0]})")
        _, G = np.unique(G, return_inverse=True)
    H = check_int("hidden", hidden, minimum=1)
    wd = check_number("weight_decay", weight_decay, minimum=0.0, finite=True)
    iters = check_int("iterations", iterations, minimum=1)
    share = check_number("validation", validation, minimum=0.0, maximum=0.9, finite=True)
    rng = np.random.default_rng(check_int("seed", seed, minimum=0))
    held = rng.random(V.shape[0]) < share
    if (~held).sum() < 10:
        raise ValueError("too few training samples after the validation split")
    if init is not None:
        if not isinstance(init, FrictionResidualNet) or init.n_joints != V.shape[1]:
            raise TypeError(f"init must be a FrictionResidualNet of {V.shape[1]} joints, got "
                            f"{init!r}")
        net = init
    else:
        std = V.std(axis=0)
        net = FrictionResidualNet(V.shape[1], H, np.where(std > 0, std, 1.0), seed)
    spread = R[~held].std(axis=0)
    spread = np.where(spread > 0, spread, 1.0)
    sp = torch.as_tensor(spread)
    n_groups = 0 if G is None else int(G.max()) + 1
    # per-group offset and drift, in units of the spread (zeros without groups)
    nuisance = torch.zeros(n_groups, 2, V.shape[1], dtype=torch.float64, requires_grad=True)
    t_scale = 1.0 if T is None or not np.any(T) else float(np.abs(T).max())

    def nuisance_at(mask):
        if G is None:
            return 0.0
        g = torch.as_tensor(G[mask])
        t = torch.as_tensor(T[mask] / t_scale)[:, None]
        return nuisance[g, 0] + nuisance[g, 1] * t

    v_tr = torch.as_tensor(V[~held])
    r_tr = torch.as_tensor(R[~held] / spread)
    params = list(net.parameters()) + ([nuisance] if n_groups else [])
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=iters,
                            line_search_fn="strong_wolfe", tolerance_grad=1e-10,
                            tolerance_change=1e-14, history_size=50)

    def closure():
        opt.zero_grad()
        e = net(v_tr) / sp + nuisance_at(~held) - r_tr
        loss = (e ** 2).mean() + wd * (net.a ** 2).sum() / V.shape[1]
        loss.backward()
        return loss

    opt.step(closure)

    def rmse(mask):
        if not mask.any():
            return (float("nan"),) * V.shape[1]
        with torch.no_grad():
            fit = net(torch.as_tensor(V[mask])).numpy()
            if G is not None:
                fit = fit + nuisance_at(mask).numpy() * spread
        e = fit - R[mask]
        return tuple(float(x) for x in np.sqrt((e ** 2).mean(axis=0)))

    return ResidualFit(net, rmse(~held), rmse(held),
                       tuple(float(x) for x in np.sqrt((R ** 2).mean(axis=0))), int(V.shape[0]))
