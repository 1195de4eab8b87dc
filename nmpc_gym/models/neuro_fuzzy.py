"""Neuro-fuzzy (first-order Takagi-Sugeno) friction model in torch, and its training.

Section 6 of the paper suggests modelling the friction ``h_F(v)`` of eq. (17) "by
neuro-fuzzy techniques ... Sugeno fuzzy systems ... where the antecedent parts of the
relations define the regressor and the consequence parts contain the parameters". For
each joint, :class:`NeuroFuzzyFriction` has ``R`` rules

    IF v is A_r THEN h_r = a_r + b_r v + g_r tanh(v / eps_t)         (r = 1..R)

with Gaussian membership functions ``A_r(v) = exp(-((v - c_r) / sigma_r)^2 / 2)`` of the
joint velocity (learnable centres ``c_r`` and widths ``sigma_r = exp(log_sigma_r)``) and
output ``h(v) = sum_r phi_r(v) h_r(v)`` with the normalised firing strengths
``phi_r = A_r / sum_k A_k`` (computed as a softmax of the log-memberships, which never
underflows). The consequent regressors ``(1, v, tanh(v / eps_t))`` are those of eq. (17)
with the Coulomb switch written as a smooth sign of fixed width ``eps_t``
(``tanh_velocity``, not learned; default 0.01 rad/s, the arm simulator's switch width):
offset, viscous slope and Coulomb jump per rule, while the rules together shape the
Stribeck dip and any asymmetry. Inside every rule the model is linear in its parameters,
so for fixed antecedents the consequents have a closed-form least-squares solution
(:meth:`NeuroFuzzyFriction.fit_consequents`, the "hybrid" step of ANFIS) used to start
gradient training.

Initialisation (:meth:`NeuroFuzzyFriction.from_data`): the centres are symmetric about
0, ``+-`` the quantiles ``(i + 1/2) / (R/2)``, ``i = 0..R/2-1``, of the speeds ``|v|`` of
each joint's data (so they are dense where the data are dense: near zero, where the
Stribeck effect is), ``R`` even; each width is the distance to the neighbouring centre
(for the rule next to 0, the distance to its mirror image); then the consequents are
fitted by least squares.

Shapes: input velocities (batch, n_joints), output torques (batch, n_joints), float64;
each joint has its own rules. :meth:`NeuroFuzzyFriction.export` gives the torch-free
:class:`~nmpc_gym.models.friction.TakagiSugenoFriction` for the compiled kernels
(:func:`~nmpc_gym.models.friction.ts_joint_friction`), equal to this module's forward pass
and its autograd derivative to rounding.

Rule count: 4 per joint by default (20 parameters per joint). On the arm's identification
data (held-out plateaus, error against the simulation truth) 4 rules fitted as well as 8
(about 0.6 % / 1.1 % of the peak friction on joints 1 / 2) and better than 6 or 12,
which start to follow the measurement noise.

Rule reduction: the SVD-based reduction of Yam (1997) was tried on trained 8-rule models:
the singular values of the matrix of normalised firing strengths sampled on the data
decay smoothly (1, 0.78, 0.48, 0.40, 0.31, 0.24, 0.14, 0.07), and keeping ``k`` singular
components with refitted consequents needed ``k = 4`` to reach the error of the plain
4-rule model, while still carrying all 8 Gaussians to build its basis (whose reduced
membership functions are no longer Gaussian, so they do not fit the kernel layout). It
does not help the fit per parameter here, so no reduction is applied.

This is the only module of the package that imports torch.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from nmpc_gym.models.friction import TakagiSugenoFriction

__all__ = ["NeuroFuzzyFriction", "TrainingResult", "TrainingSettings", "train_neuro_fuzzy"]


def _joint_samples(velocities, torques) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Check per-joint data: lists of equal-length finite 1-D arrays, none empty."""
    if isinstance(velocities, np.ndarray) or isinstance(velocities, torch.Tensor):
        raise TypeError("velocities must be a sequence with one 1-D array per joint")
    vs, hs = list(velocities), list(torques)
    if not vs:
        raise ValueError("no joints given: velocities is empty")
    if len(vs) != len(hs):
        raise ValueError(f"velocities has {len(vs)} joints but torques has {len(hs)}")
    out_v, out_h = [], []
    for j, (v, h) in enumerate(zip(vs, hs)):
        v = np.asarray(v, dtype=np.float64)
        h = np.asarray(h, dtype=np.float64)
        if v.ndim != 1 or v.shape != h.shape:
            raise ValueError(
                f"joint {j}: velocities and torques must be 1-D of equal length, got shapes "
                f"{v.shape} and {h.shape}"
            )
        if v.size == 0:
            raise ValueError(f"joint {j}: no samples")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(h))):
            raise ValueError(f"joint {j}: velocities and torques must be finite (no NaN/inf)")
        out_v.append(v)
        out_h.append(h)
    return out_v, out_h


class NeuroFuzzyFriction(nn.Module):
    """First-order Takagi-Sugeno friction model, batched over joints (module docstring).

    Parameters
    ----------
    centres:
        Initial rule centres, shape (n_joints, R) [velocity units].
    widths:
        Initial Gaussian widths (> 0), shape (n_joints, R).
    consequents:
        Initial ``(a, b, g)`` per rule, shape (n_joints, R, 3); zeros when ``None``.
    tanh_velocity:
        ``eps_t`` of the regressor ``tanh(v / eps_t)`` (> 0, fixed).
    """

    def __init__(
        self,
        centres,
        widths,
        consequents=None,
        tanh_velocity: float = 0.01,
    ):
        super().__init__()
        c = torch.as_tensor(np.array(centres, dtype=np.float64))
        w = torch.as_tensor(np.array(widths, dtype=np.float64))
        if c.ndim != 2 or c.numel() == 0:
            raise ValueError(f"centres must have shape (n_joints, R), got {tuple(c.shape)}")
        if w.shape != c.shape:
            raise ValueError(f"widths must have shape {tuple(c.shape)}, got {tuple(w.shape)}")
        if not (torch.isfinite(c).all() and torch.isfinite(w).all()) or (w <= 0).any():
            raise ValueError("centres must be finite and widths finite and > 0")
        if consequents is None:
            th = torch.zeros(c.shape + (3,), dtype=torch.float64)
        else:
            th = torch.as_tensor(np.array(consequents, dtype=np.float64))
            if th.shape != c.shape + (3,):
                raise ValueError(
                    f"consequents must have shape {tuple(c.shape) + (3,)}, got {tuple(th.shape)}"
                )
            if not torch.isfinite(th).all():
                raise ValueError("consequents must be finite")
        if isinstance(tanh_velocity, bool) or not isinstance(
            tanh_velocity, (int, float, np.floating, np.integer)
        ):
            raise TypeError(f"tanh_velocity must be a number, got {tanh_velocity!r}")
        if not (math.isfinite(tanh_velocity) and tanh_velocity > 0):
            raise ValueError(f"tanh_velocity must be finite and > 0, got {tanh_velocity}")
        self.centres = nn.Parameter(c.clone())
        self.log_widths = nn.Parameter(torch.log(w))
        self.consequents = nn.Parameter(th.clone())
        self.register_buffer(
            "tanh_velocity", torch.tensor(float(tanh_velocity), dtype=torch.float64)
        )

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_data(
        cls,
        velocities: Sequence,
        torques: Sequence,
        n_rules: int = 4,
        tanh_velocity: float = 0.01,
    ) -> NeuroFuzzyFriction:
        """A model initialised from per-joint data (module docstring).

        Parameters
        ----------
        velocities, torques:
            One 1-D array per joint.
        n_rules:
            Rules per joint, even and >= 2 (half for each direction of motion).
        tanh_velocity:
            ``eps_t`` of the Coulomb regressor.
        """
        if isinstance(n_rules, bool) or not isinstance(n_rules, (int, np.integer)):
            raise TypeError(f"n_rules must be an int, got {n_rules!r}")
        if n_rules < 2 or n_rules % 2:
            raise ValueError(f"n_rules must be even and >= 2, got {n_rules}")
        vs, hs = _joint_samples(velocities, torques)
        half = n_rules // 2
        qs = (np.arange(half) + 0.5) / half
        centres, widths = [], []
        for v in vs:
            speed = np.abs(v)
            if not np.any(speed > 0):
                raise ValueError("every joint needs data with nonzero velocities")
            pos = np.quantile(speed, qs)
            pos = np.maximum.accumulate(np.maximum(pos, 1e-6))
            for i in range(1, half):  # distinct centres
                pos[i] = max(pos[i], pos[i - 1] * (1.0 + 1e-3))
            c = np.concatenate([-pos[::-1], pos])
            gaps = np.diff(c)
            w = np.empty_like(c)
            w[0], w[-1] = gaps[0], gaps[-1]
            w[1:-1] = np.minimum(gaps[:-1], gaps[1:])
            centres.append(c)
            widths.append(w)
        model = cls(np.array(centres), np.array(widths), tanh_velocity=tanh_velocity)
        model.fit_consequents(vs, hs)
        return model

    # ------------------------------------------------------------------ evaluation
    @property
    def n_joints(self) -> int:
        return int(self.centres.shape[0])

    @property
    def n_rules(self) -> int:
        return int(self.centres.shape[1])

    def _check_input(self, v: torch.Tensor) -> torch.Tensor:
        if not isinstance(v, torch.Tensor):
            raise TypeError(f"velocities must be a torch.Tensor, got {type(v).__name__}")
        if v.ndim != 2 or v.shape[1] != self.n_joints:
            raise ValueError(
                f"velocities must have shape (batch, {self.n_joints}), got {tuple(v.shape)}"
            )
        if v.dtype != torch.float64:
            raise TypeError(f"velocities must be float64, got {v.dtype}")
        if not torch.isfinite(v).all():
            raise ValueError("velocities must be finite (no NaN or inf)")
        return v

    def firing_strengths(self, v: torch.Tensor) -> torch.Tensor:
        """Normalised firing strengths phi, shape (batch, n_joints, R)."""
        z = (v[..., None] - self.centres) / torch.exp(self.log_widths)
        return torch.softmax(-0.5 * z * z, dim=-1)

    def regressors(self, v: torch.Tensor) -> torch.Tensor:
        """Consequent regressors (1, v, tanh(v / eps_t)), shape (batch, n_joints, 3)."""
        return torch.stack([torch.ones_like(v), v, torch.tanh(v / self.tanh_velocity)], dim=-1)

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        """Friction torques, shape (batch, n_joints), for velocities of that shape."""
        v = self._check_input(v)
        phi = self.firing_strengths(v)
        y = torch.einsum("bjk,jrk->bjr", self.regressors(v), self.consequents)
        return (phi * y).sum(-1)

    def torque_and_derivative(self, v) -> tuple[np.ndarray, np.ndarray]:
        """``h(v)`` and ``dh/dv`` by autograd, NumPy in and out, shape (batch, n_joints)."""
        vt = torch.as_tensor(np.asarray(v, dtype=np.float64)).clone().requires_grad_(True)
        h = self(vt)
        (dh,) = torch.autograd.grad(h.sum(), vt)
        return h.detach().numpy(), dh.numpy()

    # ------------------------------------------------------------------ fitting
    @torch.no_grad()
    def fit_consequents(self, velocities: Sequence, torques: Sequence) -> None:
        """Set the consequents to their least-squares values for the current antecedents
        (the model is linear in them), per joint."""
        vs, hs = _joint_samples(velocities, torques)
        if len(vs) != self.n_joints:
            raise ValueError(f"expected data for {self.n_joints} joints, got {len(vs)}")
        R = self.n_rules
        for j, (v, h) in enumerate(zip(vs, hs)):
            vt = torch.as_tensor(v)
            z = (vt[:, None] - self.centres[j]) / torch.exp(self.log_widths[j])
            phi = torch.softmax(-0.5 * z * z, dim=-1)
            xi = torch.stack([torch.ones_like(vt), vt, torch.tanh(vt / self.tanh_velocity)], -1)
            A = (phi[:, :, None] * xi[:, None, :]).reshape(v.size, 3 * R)
            # a tiny ridge keeps rules without data (extrapolation) at bounded values
            lam = 1e-8 * float((A * A).sum()) / A.shape[1]
            G = A.T @ A + lam * torch.eye(3 * R, dtype=torch.float64)
            sol = torch.linalg.solve(G, A.T @ torch.as_tensor(h))
            self.consequents[j] = sol.reshape(R, 3)

    def export(self, tanh_velocity: float | None = None) -> TakagiSugenoFriction:
        """The torch-free model for the compiled kernels (same function; optionally with
        another tanh scale ``eps_t``)."""
        eps = float(self.tanh_velocity) if tanh_velocity is None else tanh_velocity
        return TakagiSugenoFriction(
            centres=self.centres.detach().numpy().copy(),
            widths=torch.exp(self.log_widths).detach().numpy().copy(),
            consequents=self.consequents.detach().numpy().copy(),
            tanh_velocity=eps,
        )

    @classmethod
    def from_exported(cls, model: TakagiSugenoFriction) -> NeuroFuzzyFriction:
        """The torch module of an exported model."""
        if not isinstance(model, TakagiSugenoFriction):
            raise TypeError(f"expected a TakagiSugenoFriction, got {type(model).__name__}")
        return cls(model.centres, model.widths, model.consequents, model.tanh_velocity)

    @classmethod
    def from_state_dict(cls, state: dict) -> NeuroFuzzyFriction:
        """A model with the shapes of a saved ``state_dict``, loaded from it.

        Raises
        ------
        ValueError
            If ``state`` is not the ``state_dict`` of a :class:`NeuroFuzzyFriction`
            (other keys, non-tensor or non-float entries, inconsistent shapes, or values
            the model rejects).
        """
        needed = {"centres", "log_widths", "consequents", "tanh_velocity"}
        if not isinstance(state, dict) or set(state) != needed:
            got = sorted(map(str, state)) if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"not a NeuroFuzzyFriction state_dict: expected keys "
                             f"{sorted(needed)}, got {got}")
        for key in sorted(needed):
            t = state[key]
            if not isinstance(t, torch.Tensor) or not t.is_floating_point():
                what = f"dtype {t.dtype}" if isinstance(t, torch.Tensor) else type(t).__name__
                raise ValueError(f"not a NeuroFuzzyFriction state_dict: {key!r} must be a "
                                 f"floating-point tensor, got {what}")
        c, lw, th, eps = (state[k] for k in ("centres", "log_widths", "consequents",
                                              "tanh_velocity"))
        if c.ndim != 2 or c.numel() == 0:
            raise ValueError(f"not a NeuroFuzzyFriction state_dict: 'centres' must have shape "
                             f"(n_joints, R), got {tuple(c.shape)}")
        shapes = {"log_widths": (lw, tuple(c.shape)), "consequents": (th, tuple(c.shape) + (3,)),
                  "tanh_velocity": (eps, ())}
        for key, (t, shape) in shapes.items():
            if tuple(t.shape) != shape:
                raise ValueError(f"not a NeuroFuzzyFriction state_dict: {key!r} must have shape "
                                 f"{shape} (from 'centres' {tuple(c.shape)}), got "
                                 f"{tuple(t.shape)}")
        for key in sorted(needed):
            if not bool(torch.isfinite(state[key]).all()):
                raise ValueError(f"not a valid NeuroFuzzyFriction state_dict: {key!r} must be "
                                 "finite (no NaN or inf)")
        try:
            with np.errstate(over="ignore"):  # a huge log width: inf, rejected below
                widths = np.exp(lw.detach().cpu().numpy().astype(np.float64))
            model = cls(c.detach().cpu().numpy(), widths, th.detach().cpu().numpy(),
                        tanh_velocity=float(eps))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"not a valid NeuroFuzzyFriction state_dict: {exc}") from None
        try:
            model.load_state_dict(state)
        except RuntimeError as exc:  # pragma: no cover - the checks above catch it first
            raise ValueError(f"not a NeuroFuzzyFriction state_dict: {exc}") from None
        return model

    @classmethod
    def load(cls, path, *, sha256: str | None = None) -> NeuroFuzzyFriction:
        """A model from a ``.pt`` file written by ``train/friction.py`` (its ``state_dict``).

        The file is read with ``torch.load(..., weights_only=True)`` (tensors only, no
        code). Its SHA-256 is verified when one is available: ``sha256`` if given, else the
        ``state_dict_sha256`` of the training record ``<name>.json`` next to the file when
        that record names this file.

        Raises
        ------
        FileNotFoundError
            If there is no such file.
        ValueError
            If the file is truncated or corrupted, its checksum does not match, or it does
            not hold a :class:`NeuroFuzzyFriction` ``state_dict`` (wrong keys or shapes).
        """
        import hashlib
        import io
        import json
        from pathlib import Path

        path = Path(path)
        recover = "regenerate it with train/friction.py (or restore the file)"
        if not path.is_file():
            raise FileNotFoundError(f"no neuro-fuzzy model file {path}; {recover}")
        if sha256 is not None and not isinstance(sha256, str):
            raise TypeError(f"sha256 must be a hex string or None, got {type(sha256).__name__}")
        expected = sha256
        record = path.with_suffix(".json")
        if expected is None and record.is_file():
            try:
                rec = json.loads(record.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                rec = None
            if (isinstance(rec, dict) and isinstance(rec.get("files"), dict)
                    and rec["files"].get("state_dict") == path.name
                    and isinstance(rec.get("state_dict_sha256"), str)):
                expected = rec["state_dict_sha256"]
        raw = path.read_bytes()
        if expected is not None:
            got = hashlib.sha256(raw).hexdigest()
            if got != expected.lower():
                raise ValueError(
                    f"{path}: the SHA-256 checksum of the model file does not match its "
                    f"training record (expected {expected}, got {got}): the file is corrupted "
                    f"or was changed; {recover}"
                )
        try:
            state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
            raise ValueError(
                f"{path} is not a readable torch state_dict file (truncated or corrupted: "
                f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                f"{recover}"
            ) from None
        try:
            return cls.from_state_dict(state)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}; {recover}") from None


@dataclass(frozen=True)
class TrainingSettings:
    """Settings of :func:`train_neuro_fuzzy`."""

    optimizer: str = "lbfgs"
    """"lbfgs" (full batch, strong Wolfe line search) or "adam"."""
    max_epochs: int = 60
    """Outer iterations; each is ``steps_per_epoch`` optimiser steps, then a validation."""
    steps_per_epoch: int = 10
    """Optimiser steps (L-BFGS iterations or Adam steps) per epoch."""
    learning_rate: float = 1.0
    """Step size (1 suits L-BFGS; about 1e-2 suits Adam)."""
    patience: int = 6
    """Epochs without a validation improvement before stopping early."""
    min_improvement: float = 1e-4
    """Relative decrease of the validation RMSE that counts as an improvement."""

    def __post_init__(self):
        if self.optimizer not in ("lbfgs", "adam"):
            raise ValueError(f"optimizer must be 'lbfgs' or 'adam', got {self.optimizer!r}")
        for name in ("max_epochs", "steps_per_epoch", "patience"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise TypeError(f"{name} must be an int, got {value!r}")
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        for name in ("learning_rate", "min_improvement"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"{name} must be a number, got {value!r}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if not (math.isfinite(self.min_improvement) and self.min_improvement >= 0):
            raise ValueError(f"min_improvement must be >= 0, got {self.min_improvement}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TrainingResult:
    """What :func:`train_neuro_fuzzy` did."""

    train_loss: tuple[float, ...]
    """Training loss (mean over joints of the per-joint MSE) after each epoch."""
    validation_rmse: tuple[float, ...]
    """Validation RMSE (all joints pooled) after each epoch."""
    initial_train_loss: float
    """Training loss before the first step (after the least-squares start)."""
    best_epoch: int
    """Epoch whose parameters were kept (0: the start)."""
    best_validation_rmse: float
    stopped_early: bool
    seconds: float


def _stack(vs: list[np.ndarray], hs: list[np.ndarray]):
    """Pad per-joint data into (N, n_joints) tensors plus a mask."""
    n = max(v.size for v in vs)
    V = torch.zeros((n, len(vs)), dtype=torch.float64)
    H = torch.zeros_like(V)
    M = torch.zeros_like(V)
    for j, (v, h) in enumerate(zip(vs, hs)):
        V[: v.size, j] = torch.as_tensor(v)
        H[: v.size, j] = torch.as_tensor(h)
        M[: v.size, j] = 1.0
    return V, H, M


def train_neuro_fuzzy(
    model: NeuroFuzzyFriction,
    train: tuple[Sequence, Sequence],
    validation: tuple[Sequence, Sequence],
    settings: TrainingSettings | None = None,
    progress: Callable[[int, float, float], None] | None = None,
) -> TrainingResult:
    """Train all parameters of ``model`` on per-joint data, early-stopping on validation.

    Parameters
    ----------
    model:
        The model (e.g. from :meth:`NeuroFuzzyFriction.from_data`); trained in place and
        left with the parameters of the best validation epoch.
    train, validation:
        ``(velocities, torques)``, each one 1-D array per joint.
    settings:
        :class:`TrainingSettings` (defaults when ``None``).
    progress:
        Called after each epoch with ``(epoch, train_loss, validation_rmse)``.
    """
    if not isinstance(model, NeuroFuzzyFriction):
        raise TypeError(f"model must be a NeuroFuzzyFriction, got {type(model).__name__}")
    settings = TrainingSettings() if settings is None else settings
    if not isinstance(settings, TrainingSettings):
        raise TypeError(f"settings must be TrainingSettings, got {type(settings).__name__}")
    tv, th = _joint_samples(*train)
    vv, vh = _joint_samples(*validation)
    for name, data in (("train", tv), ("validation", vv)):
        if len(data) != model.n_joints:
            raise ValueError(f"{name} data has {len(data)} joints, the model {model.n_joints}")
    V, H, M = _stack(tv, th)
    Vv, Hv, Mv = _stack(vv, vh)
    counts = M.sum(0)

    def loss_fn() -> torch.Tensor:
        r = (model(V) - H) * M
        return ((r * r).sum(0) / counts).mean()

    @torch.no_grad()
    def val_rmse() -> float:
        r = (model(Vv) - Hv) * Mv
        return float(torch.sqrt((r * r).sum() / Mv.sum()))

    if settings.optimizer == "lbfgs":
        opt = torch.optim.LBFGS(model.parameters(), lr=settings.learning_rate,
                                max_iter=settings.steps_per_epoch, history_size=50,
                                line_search_fn="strong_wolfe")
    else:
        opt = torch.optim.Adam(model.parameters(), lr=settings.learning_rate)

    def closure():
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        return loss

    t0 = time.perf_counter()
    with torch.no_grad():
        initial = float(loss_fn())
    best = val_rmse()
    best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
    best_epoch, since, stopped = 0, 0, False
    losses, vals = [], []
    for epoch in range(1, settings.max_epochs + 1):
        if settings.optimizer == "lbfgs":
            opt.step(closure)
        else:
            for _ in range(settings.steps_per_epoch):
                opt.step(closure)
        with torch.no_grad():
            loss = float(loss_fn())
        val = val_rmse()
        if not (math.isfinite(loss) and math.isfinite(val)):
            stopped = True
            break
        losses.append(loss)
        vals.append(val)
        if progress is not None:
            progress(epoch, loss, val)
        if val < best * (1.0 - settings.min_improvement):
            best, best_epoch, since = val, epoch, 0
            best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
        else:
            since += 1
            if since >= settings.patience:
                stopped = True
                break
    model.load_state_dict(best_state)
    return TrainingResult(
        train_loss=tuple(losses), validation_rmse=tuple(vals), initial_train_loss=initial,
        best_epoch=best_epoch, best_validation_rmse=best, stopped_early=stopped,
        seconds=time.perf_counter() - t0,
    )
