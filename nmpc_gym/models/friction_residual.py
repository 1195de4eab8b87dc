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
:func:`fit_neuro_fuzzy_friction` fits the other learned form, a neuro-fuzzy model of the
whole friction, to the same kind of samples in the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from nmpc_gym.models.friction import LinearFrictionParams, ResidualFriction
from nmpc_gym.validation import check_int, check_number

__all__ = ["FrictionResidualNet", "ResidualFit", "fit_friction_residual",
           "fit_neuro_fuzzy_friction"]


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
    """A fitted model (:class:`FrictionResidualNet`, or the
    :class:`~nmpc_gym.models.neuro_fuzzy.NeuroFuzzyFriction` of
    :func:`fit_neuro_fuzzy_friction`), its training and held-out RMS errors per joint
    [torque units] and the RMS of the targets (what the model explains)."""

    net: nn.Module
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


def _inputs(velocities, targets, groups, times, weight_decay, seed):
    """The checked samples, groups, times, weight decay and seed of a fit."""
    V = _samples("velocities", velocities)
    R = _samples("targets", targets, V.shape)
    G, T = _groups(V, groups, times)
    wd = check_number("weight_decay", weight_decay, minimum=0.0, finite=True)
    return V, R, G, T, wd, check_int("seed", seed, minimum=0)


def _groups(V, groups, times):
    if (groups is None) != (times is None):
        raise ValueError("give groups and times together (or neither)")
    if groups is None:
        return None, None
    G = np.asarray(groups)
    T = np.asarray(times, dtype=np.float64)
    if G.shape != (V.shape[0],) or T.shape != (V.shape[0],) or \
            not np.issubdtype(G.dtype, np.integer) or not np.all(np.isfinite(T)):
        raise ValueError(f"groups (ints) and times (finite) need one entry per sample "
                         f"({V.shape[0]})")
    return np.unique(G, return_inverse=True)[1], T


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
    V, R, G, T, wd, seed = _inputs(velocities, targets, groups, times, weight_decay, seed)
    H = check_int("hidden", hidden, minimum=1)
    if init is not None:
        if not isinstance(init, FrictionResidualNet) or init.n_joints != V.shape[1]:
            raise TypeError(f"init must be a FrictionResidualNet of {V.shape[1]} joints, got "
                            f"{init!r}")
        net = init
    else:
        std = V.std(axis=0)
        net = FrictionResidualNet(V.shape[1], H, np.where(std > 0, std, 1.0), seed)
    return _fit(net, net, lambda sp: wd * (net.a ** 2).sum() / V.shape[1], V, R, G, T,
                iterations, validation, seed)


def fit_neuro_fuzzy_friction(velocities, targets, *, rules: int = 6,
                             tanh_velocity: float = 0.01, weight_decay: float = 1e-6,
                             iterations: int = 300, validation: float = 0.2, seed: int = 0,
                             init=None, groups=None, times=None, prior=None,
                             prior_weight: float = 0.1) -> ResidualFit:
    """Fit a neuro-fuzzy (Takagi-Sugeno) model of the **whole** friction ``h(v)`` to the
    samples ``(velocities, targets)`` (targets: the friction torque, not a residual),
    with the per-group offset and drift of :func:`fit_friction_residual` beside it.

    The model is held at ``h(0) = 0`` during the fit (its output minus its value at rest:
    a constant is the groups' offsets' to carry) and the fitted model is returned in that
    form (its rules' offsets ``a_r`` shifted by ``-h(0)``, exact since the normalised
    firing strengths sum to 1). ``init``: a
    :class:`~nmpc_gym.models.neuro_fuzzy.NeuroFuzzyFriction` to start from (the rounds),
    else :meth:`~nmpc_gym.models.neuro_fuzzy.NeuroFuzzyFriction.from_data` with ``rules``
    per joint and the Coulomb regressor's width ``tanh_velocity``. ``weight_decay``: on
    the consequents (in units of each joint's target spread).

    ``prior``: a friction model (``evaluate(V) -> (h, dh)``, e.g. the nominal one) whose
    shape the model is pulled to **outside** the data's velocity range, where the data say
    nothing (a Takagi-Sugeno model extrapolates its outermost rules linearly, and a rule
    fitted on one side of zero only says nothing of the other): from the edge of the data's
    range the model should change as the prior does, ``h(v) - h(v_edge) = h_prior(v) -
    h_prior(v_edge)`` (so the learned correction is held at its value at the edge, as the
    residual network's is). :data:`PRIOR_POINTS` velocities per joint over ``+-`` twice
    the data's largest speed, those outside the data's 0.5-99.5 % quantile range (widened
    by a tenth of it) kept, ``v_edge`` the range's end on their side; their squared error
    (in units of the spread) weighted by ``prior_weight`` beside the data's. None: no pull.
    """
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction

    V, R, G, T, wd, seed = _inputs(velocities, targets, groups, times, weight_decay, seed)
    if init is not None:
        if not isinstance(init, NeuroFuzzyFriction) or init.n_joints != V.shape[1]:
            raise TypeError(f"init must be a NeuroFuzzyFriction of {V.shape[1]} joints, got "
                            f"{init!r}")
        nf = init
    else:
        check_int("rules", rules, minimum=2)
        nf = NeuroFuzzyFriction.from_data(list(V.T), list(R.T), n_rules=rules,
                                          tanh_velocity=tanh_velocity)
    rest = torch.zeros(1, V.shape[1], dtype=torch.float64)

    def forward(v):
        return nf(v) - nf(rest)

    def penalty(sp):
        return wd * ((nf.consequents / sp[:, None, None]) ** 2).mean()

    anchors = None if prior is None else _prior_anchors(V, prior)
    w_prior = check_number("prior_weight", prior_weight, minimum=0.0, finite=True)

    def loss_extra(sp):
        if anchors is None:
            return penalty(sp)
        va, v_edge, dh, mask = anchors
        e = (forward(va) - forward(v_edge) - dh) / sp
        return penalty(sp) + w_prior * ((e ** 2) * mask).sum() / mask.sum()

    fit = _fit(nf, forward, loss_extra, V, R, G, T, iterations, validation, seed)
    with torch.no_grad():  # fold h(0) = 0 into the rules
        nf.consequents[:, :, 0] -= nf(rest)[0][:, None]
    return fit


#: Velocities per joint where :func:`fit_neuro_fuzzy_friction`'s prior is evaluated.
PRIOR_POINTS = 64


def _prior_anchors(V, prior):
    """``(velocities, their data edges, prior's change from the edge, mask)``: the points
    outside the data's range (mask 1) and the edge of the range on their side, per joint
    (torch tensors, shape (PRIOR_POINTS, n_joints))."""
    lo, hi = np.quantile(V, 0.005, axis=0), np.quantile(V, 0.995, axis=0)
    pad = 0.1 * (hi - lo)
    span = 2.0 * np.maximum(np.abs(V).max(axis=0), 1e-9)
    grid = np.linspace(-1.0, 1.0, PRIOR_POINTS)[:, None] * span
    mask = ((grid < lo - pad) | (grid > hi + pad)).astype(np.float64)
    if not mask.any():
        mask[[0, -1]] = 1.0
    edge = np.where(grid < 0.5 * (lo + hi), lo, hi)
    dh = (np.asarray(prior.evaluate(grid)[0], dtype=np.float64)
          - np.asarray(prior.evaluate(edge)[0], dtype=np.float64))
    return tuple(torch.as_tensor(x) for x in (grid, edge, dh, mask))


def _fit(module, forward, penalty, V, R, G, T, iterations, validation, seed) -> ResidualFit:
    """Full-batch L-BFGS of ``forward`` (``module``'s parameters and the groups' offsets
    and drifts) on the standardised squared error plus ``penalty(spread)``."""
    iters = check_int("iterations", iterations, minimum=1)
    share = check_number("validation", validation, minimum=0.0, maximum=0.9, finite=True)
    rng = np.random.default_rng(seed)
    held = rng.random(V.shape[0]) < share
    if (~held).sum() < 10:
        raise ValueError("too few training samples after the validation split")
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
    params = list(module.parameters()) + ([nuisance] if n_groups else [])
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=iters,
                            line_search_fn="strong_wolfe", tolerance_grad=1e-10,
                            tolerance_change=1e-14, history_size=50)

    def closure():
        opt.zero_grad()
        e = forward(v_tr) / sp + nuisance_at(~held) - r_tr
        loss = (e ** 2).mean() + penalty(sp)
        loss.backward()
        return loss

    opt.step(closure)

    def rmse(mask):
        if not mask.any():
            return (float("nan"),) * V.shape[1]
        with torch.no_grad():
            fit = forward(torch.as_tensor(V[mask])).numpy()
            if G is not None:
                fit = fit + nuisance_at(mask).numpy() * spread
        e = fit - R[mask]
        return tuple(float(x) for x in np.sqrt((e ** 2).mean(axis=0)))

    return ResidualFit(module, rmse(~held), rmse(held),
                       tuple(float(x) for x in np.sqrt((R ** 2).mean(axis=0))), int(V.shape[0]))
