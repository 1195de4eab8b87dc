"""Plants from equations: sympy dynamics turned into the compiled kernels of a
:class:`~nmpc_gym.plants.spec.PlantSpec`, with exact Jacobians.

A user writes a plant's continuous dynamics, measured and tracked outputs, optional
penalty residuals, termination conditions and friction **symbolically**, with named
states, inputs and parameters (the parameter names are the fields of the plant's frozen
params dataclass, in ``as_array()`` order), as a function of a :class:`PlantSymbols`::

    def equations(s):                      # s.theta, s.omega, s.tau, s.m, ... (sympy)
        h = s.friction(0, s.omega)         # h_f of input 0 at the velocity omega
        J = s.m * s.l**2 + s.J0
        return PlantEquations(
            rhs=[s.omega, (s.tau - h - s.m * s.g * s.l * sympy.sin(s.theta)) / J],
            measured={"theta": s.theta}, tracked={"theta": s.theta},
            penalty=[Bound(s.omega, lower=-s.limit, upper=s.limit)],
            status=[("overspeed", sympy.Abs(s.omega))])

    plant = generate_plant(equations, name="pendulum", states=("theta", "omega"),
                           inputs=("tau",), params_cls=PendulumParams)
    spec = PlantSpec(**plant.spec_fields({"theta": "rad", "omega": "rad/s",
                                          "tau": "N*m"}), u_low=..., ...)

:func:`generate_plant` differentiates the equations with sympy, shares common
subexpressions (``sympy.cse``) and prints the numba source of the kernels ``rhs``,
``rhs_jac`` (exact ``df/dx`` and ``df/dud``), an RK4 ``step``, ``track``, ``measure``,
``penalty``, ``friction_acting`` and ``status`` (signatures in :mod:`nmpc_gym.plants.spec`);
the CasADi form for the reference solver (:mod:`nmpc_gym.plants.casadi_forms`) is
converted from the same expressions (:meth:`GeneratedPlant.casadi`, named in the spec's
``symbolic`` field).

**Friction** enters as ``s.friction(j, v)``: the friction torque/force ``h_f(v)`` of input
``j`` (row ``fp[j]`` of the friction model) at the velocity expression ``v``. The kernels
evaluate it with the spec's friction kernel, ``h, dh = fk(v, fp, j)``, at run time, and the
Jacobians use ``dh`` by the chain rule (``d h_f(v) / dx = dh * dv/dx``), as the
hand-written plants do; the friction model stays a run-time choice.

**Mechanical form.** Second-order dynamics ``M(x) a = F(x, ud, h_f)`` may be given as
``mass_matrix`` and ``forces`` (``a`` the last ``k`` state derivatives, ``rhs`` then the
first ``nx - k``): the kernels compute ``M^-1`` by its adjugate (``k <= 4``) and the
Jacobian as ``M^-1 (dF/dx - dM/dx a)``, which keeps the code as short as a hand-written
solve (a symbolic inverse differentiated by sympy is not).

**Penalty** residuals are dead zones: :class:`Bound` ``(c, lower, upper)`` is the residual
``sqrt(weight) * (c - upper)`` above ``upper``, ``sqrt(weight) * (c - lower)`` below
``lower`` and 0 between; ``s.limit`` is the penalty's ``limit`` (``pen[1]``); a weight
``<= 0`` switches all residuals off. **Status**: ``(reason, e)`` pairs; the state is
non-physical with code ``1 + i`` when ``e_i > limits[i]`` (the env's status limits).

**Cache.** The generated source is written once to a cache folder,
``$NMPC_GYM_CACHE_DIR/generated`` or ``$XDG_CACHE_HOME/nmpc_gym/generated`` (default
``~/.cache/nmpc_gym/generated``), as a file named by a hash of the equations (the source
file that defines the equations function, the names and the generator's version) and
imported from there as a module, so numba's ``cache=True`` finds its compiled kernels in
the next process: a second process neither imports sympy nor recompiles. The equations
function's whole source file is hashed; an equations function that calls code of other
modules should change ``version=`` when that code changes. A file is written to a
temporary name and linked into place only if absent (atomic; two processes generating
at once write equal files and the first one wins; :mod:`nmpc_gym.plants.symbolic_cache`).
The kernels' source is printed by :mod:`nmpc_gym.plants.symbolic_codegen`.

**Why sympy, not CasADi.** sympy gives expressions that we can differentiate, simplify
and print as plain Python/numba code: the compiled kernels need no C compiler and have no
run-time dependency (sympy is needed only to generate, ``pip install
'nmpc_gym[symbolic]'``). CasADi's code generation emits C, and its functions cannot be
called from numba-compiled code; the CasADi form the reference solver needs comes from the
same sympy expressions (:func:`~nmpc_gym.plants.casadi_forms.sympy_to_casadi`).
"""

from __future__ import annotations

import keyword
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from nmpc_gym.plants.symbolic_cache import (
    cache_dir,
    cache_key,
    equations_source,
    import_file,
    write_once,
)

if TYPE_CHECKING:
    from nmpc_gym.plants.symbolic_codegen import _Generator

__all__ = ["GENERATOR_VERSION", "Bound", "GeneratedPlant", "PlantEquations", "PlantSymbols",
           "generate_plant", "require_sympy"]

#: Version of the generated code's form; part of the cache key (bump on any change of
#: what :func:`generate_plant` writes).
GENERATOR_VERSION = "1"

_RESERVED = frozenset({"states", "inputs", "params", "limit", "friction", "names"})


def require_sympy():
    """The ``sympy`` module, or an ``ImportError`` that says how to install it."""
    try:
        import sympy
    except ImportError as exc:  # pragma: no cover - sympy is installed in the test env
        raise ImportError("generating a plant from equations needs sympy: pip install "
                          "'nmpc_gym[symbolic]'") from exc
    return sympy


# --------------------------------------------------------------------------------------
# What the user writes
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bound:
    """A dead-zone penalty residual on the expression ``expr`` (of states and parameters):
    ``expr - upper`` above ``upper``, ``expr - lower`` below ``lower``, 0 between (times
    ``sqrt(weight)``); ``None`` for a side without a bound. ``lower``/``upper`` may use
    ``PlantSymbols.limit`` (the penalty's ``limit``)."""

    expr: Any
    lower: Any = None
    upper: Any = None

    def __post_init__(self):
        if self.lower is None and self.upper is None:
            raise ValueError("a Bound needs a lower or an upper bound (or both)")


@dataclass(frozen=True)
class PlantEquations:
    """A plant's equations in sympy (see the module docstring).

    :param rhs: ``dx/dt`` (``nx`` expressions of states, inputs ``ud = u + d``, parameters
        and friction terms), or, with ``mass_matrix``, its first ``nx - k`` rows.
    :param measured: measured outputs ``{name: h_i(x, p)}``, in order.
    :param tracked: tracked outputs ``{name: g_i(x, p)}``, in order.
    :param mass_matrix: optional ``k x k`` matrix ``M(x, p)`` (nested sequences or a sympy
        Matrix): the last ``k`` state derivatives ``a`` solve ``M a = forces``.
    :param forces: the ``k`` right-hand sides ``F(x, ud, p, h_f)`` of the mass-matrix form.
    :param penalty: penalty residuals (:class:`Bound`), cost ``|r|^2 / 2``.
    :param status: ``(reason, e)`` pairs: ``e(x, ud, p) > limits[i]`` ends the episode.
    """

    rhs: Sequence[Any]
    measured: Mapping[str, Any]
    tracked: Mapping[str, Any]
    mass_matrix: Any = None
    forces: Sequence[Any] | None = None
    penalty: Sequence[Bound] = ()
    status: Sequence[tuple[str, Any]] = ()


class PlantSymbols:
    """The sympy symbols a plant's equations are written in: one attribute per state,
    input and parameter name (real symbols), ``states``/``inputs``/``params`` (tuples in
    order), ``limit`` (the penalty's limit) and :meth:`friction`."""

    def __init__(self, states: Sequence[str], inputs: Sequence[str], params: Sequence[str]):
        sp = require_sympy()
        self.names = (tuple(states), tuple(inputs), tuple(params))
        mk = lambda names: tuple(sp.Symbol(n, real=True) for n in names)  # noqa: E731
        self.states, self.inputs, self.params = (mk(n) for n in self.names)
        for sym in self.states + self.inputs + self.params:
            setattr(self, sym.name, sym)
        self.limit = sp.Symbol("limit", real=True)
        self._friction: dict[int, tuple[Any, Any]] = {}

    def friction(self, j: int, velocity):
        """The friction torque/force ``h_f(velocity)`` of input ``j`` (friction row
        ``fp[j]``), a symbol the kernels evaluate with the friction model at run time.
        ``velocity`` is an expression of states, inputs and parameters; each input has at
        most one friction term (calling again with the same velocity returns it)."""
        sp = require_sympy()
        nu = len(self.inputs)
        if isinstance(j, bool) or not isinstance(j, int) or not 0 <= j < nu:
            raise ValueError(f"friction(j, v): j must be an input index in 0..{nu - 1}, "
                             f"got {j!r}")
        v = sp.sympify(velocity)
        old = self._friction.get(j)
        if old is not None:
            if sp.simplify(old[1] - v) != 0:
                raise ValueError(f"friction of input {j} is already used at velocity "
                                 f"{old[1]}, now at {v}: one friction term per input")
            return old[0]
        h = sp.Symbol(f"h_f{j}", real=True)
        self._friction[j] = (h, v)
        return h


def _check_names(what: str, names) -> tuple[str, ...]:
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        raise TypeError(f"{what} must be a sequence of names (strings), got {names!r}")
    names = tuple(names)
    for n in names:
        if not n.isidentifier() or keyword.iskeyword(n) or n in _RESERVED:
            raise ValueError(f"{what}: {n!r} is not allowed (an identifier, not a keyword, "
                             f"not one of {sorted(_RESERVED)})")
    return names


# --------------------------------------------------------------------------------------
# The result
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class GeneratedPlant:
    """The kernels generated from a plant's equations, and what a
    :class:`~nmpc_gym.plants.spec.PlantSpec` needs from them (:meth:`spec_fields`)."""

    name: str
    params_cls: type
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    param_names: tuple[str, ...]
    output_names: tuple[str, ...]
    tracked_names: tuple[str, ...]
    termination_reasons: tuple[str, ...]
    n_penalty: int
    work_size: int
    kernels: Any
    """The :class:`~nmpc_gym.plants.spec.PlantKernels` (compiled on first call)."""
    module: Any
    """The generated module (its ``accel`` is the scalar ``dx/dt`` of the RK4 step)."""
    path: Path
    """Where the generated source is."""
    equations: Callable = field(repr=False)
    version: str = ""

    @property
    def symbolic(self) -> str:
        """The spec's ``symbolic`` field: the builder of the CasADi form."""
        return f"{__name__}:casadi_{self.name}"

    def spec_fields(self, units: Mapping[str, Any]) -> dict[str, Any]:
        """The :class:`~nmpc_gym.plants.spec.PlantSpec` fields that come from the
        equations: ``name``, ``params_cls``, the signals (``states``, ``inputs``,
        ``outputs``, ``tracked``, with their units from ``units``, a mapping signal name
        -> unit, or -> ``(unit, description)``, that covers every state, input and output
        name), ``kernels``,
        ``work_size``, ``n_penalty`` and the CasADi builder ``symbolic``. The status
        kernel's reasons are :attr:`termination_reasons` (for the spec's ``Safety``)."""
        from nmpc_gym.plants.parts import Signal, Signals

        if not isinstance(units, Mapping):
            raise TypeError(f"units must be a mapping signal name -> unit, got {units!r}")
        names = (self.state_names + self.input_names + self.output_names
                 + self.tracked_names)
        missing = sorted({n for n in names if n not in units})
        if missing:
            raise ValueError(f"{self.name}: no unit for {missing} (units must name every "
                             f"state, input and output)")

        def one(n):
            u = units[n]
            return Signal(n, *u) if isinstance(u, tuple) else Signal(n, u)

        def sig(group):
            return Signals(tuple(one(n) for n in group))

        return dict(name=self.name, params_cls=self.params_cls,
                    states=sig(self.state_names), inputs=sig(self.input_names),
                    outputs=sig(self.output_names), tracked=sig(self.tracked_names),
                    kernels=self.kernels, work_size=self.work_size, n_penalty=self.n_penalty,
                    symbolic=self.symbolic)

    def casadi(self):
        """The CasADi form of the plant (:class:`~nmpc_gym.plants.casadi_forms.SymbolicPlant`)
        for the reference solver, converted from the same sympy equations."""
        import casadi as ca

        from nmpc_gym.plants.casadi_forms import SymbolicPlant, sympy_to_casadi

        gen = _build_generator(self.equations, self.name, self.state_names, self.input_names,
                               self.param_names, self.path.stem)
        nx, nu, npar = len(self.state_names), len(self.input_names), len(self.param_names)

        def base(x, p, ud=None):
            m = {s: x[i] for i, s in enumerate(gen.X)}
            m.update({s: p[i] for i, s in enumerate(gen.P)})
            if ud is not None:
                m.update({s: ud[i] for i, s in enumerate(gen.U)})
            return m

        def rhs(x, ud, p, friction):
            m, memo = base(x, p, ud), {}
            for j in sorted(gen.HF):
                m[gen.HF[j]] = friction(sympy_to_casadi(gen.fric[j], m, memo), j)
            for s, e in gen.defs:  # mass form: in dependency order
                m[s] = sympy_to_casadi(e, m, memo)
            return ca.vertcat(*(sympy_to_casadi(e, m, memo) for e in gen.f_exprs()))

        def track(x, p):
            m, memo = base(x, p), {}
            return ca.vertcat(*(sympy_to_casadi(e, m, memo) for e in gen.tracked.values()))

        def penalty(x, p, pen):
            if not gen.penalty:
                return ca.SX.zeros(1)
            m, memo = base(x, p), {}
            m[gen.lim] = pen[1]
            sw = ca.sqrt(ca.fmax(pen[0], 0.0))
            res = []
            for c, lo, hi in gen.penalty:
                cc = sympy_to_casadi(c, m, memo)
                r = ca.SX(0.0)
                if lo is not None:
                    b = sympy_to_casadi(lo, m, memo)
                    r = ca.if_else(cc < b, cc - b, r)
                if hi is not None:
                    b = sympy_to_casadi(hi, m, memo)
                    r = ca.if_else(cc > b, cc - b, r)
                res.append(sw * r)
            return ca.vertcat(*res)

        n_friction = max(gen.HF) + 1 if gen.HF else 0
        return SymbolicPlant(self.name, nx, nu, npar, len(self.tracked_names), self.n_penalty,
                             rhs, track, penalty, n_friction=n_friction)


_GENERATED: dict[str, GeneratedPlant] = {}


def __getattr__(attr: str):
    """``casadi_<plant>``: the CasADi builder of a plant generated in this process (what a
    generated spec's ``symbolic`` names)."""
    if attr.startswith("casadi_"):
        name = attr[len("casadi_"):]
        plant = _GENERATED.get(name)
        if plant is None:
            raise AttributeError(f"no plant {name!r} was generated in this process (import "
                                 f"the module that generates it first)")
        return plant.casadi
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")


def _build_generator(equations, name, states, inputs, params, key) -> _Generator:
    from nmpc_gym.plants.symbolic_codegen import _Generator

    syms = PlantSymbols(states, inputs, params)
    eqs = equations(syms)
    if not isinstance(eqs, PlantEquations):
        raise TypeError(f"{name}: the equations function must return a PlantEquations, got "
                        f"{type(eqs).__name__}")
    return _Generator(name, states, inputs, params, eqs, syms, key)


def generate_plant(equations: Callable[[PlantSymbols], PlantEquations], *, name: str,
                   states: Sequence[str], inputs: Sequence[str], params_cls: type,
                   version: str = "", cache: str | os.PathLike | None = None,
                   ) -> GeneratedPlant:
    """The compiled kernels of the plant whose equations ``equations(s)`` returns (see
    the module docstring), generated once and cached.

    :param equations: ``equations(s: PlantSymbols) -> PlantEquations``.
    :param name: the plant's registry name (an identifier).
    :param states: state names, in the order of ``x``.
    :param inputs: input names, in the order of ``u``.
    :param params_cls: the frozen params dataclass; its fields (``as_array()`` order) are
        the parameter names.
    :param version: a string to change when code the equations call (outside their source
        file) changes; part of the cache key.
    :param cache: the cache folder (default
        :func:`~nmpc_gym.plants.symbolic_cache.cache_dir`).
    """
    from nmpc_gym.plants.spec import PlantKernels

    if not callable(equations):
        raise TypeError(f"equations must be a function of the PlantSymbols, got {equations!r}")
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be an identifier, got {name!r}")
    states = _check_names("states", states)
    inputs = _check_names("inputs", inputs)
    try:
        params = tuple(f.name for f in fields(params_cls))
    except TypeError:
        raise TypeError(f"params_cls must be a dataclass, got {params_cls!r}") from None
    params = _check_names("params_cls fields", params)
    if not states or not inputs:
        raise ValueError("a plant needs at least one state and one input")
    every = states + inputs + params
    dup = sorted({n for n in every if every.count(n) > 1})
    if dup:
        raise ValueError(f"states, inputs and parameters need distinct names; repeated: {dup}")
    if not isinstance(version, str):
        raise TypeError(f"version must be a string, got {version!r}")
    folder = Path(cache) if cache is not None else cache_dir()
    source = equations_source(equations)
    gen = None
    if source is None:  # no source file to hash: hash the equations themselves
        gen = _build_generator(equations, name, states, inputs, params, "")
        material = repr([gen.f_exprs(), gen.defs, gen.jac_exprs()[0], gen.measured,
                         gen.tracked, gen.penalty, gen.status, gen.fric]).encode()
    else:
        material = source
    digest = cache_key([GENERATOR_VERSION, name, states, inputs, params, version,
                        getattr(equations, "__qualname__", "")], material)
    path = folder / f"{name}_{digest}.py"
    if not path.exists():
        if gen is None:
            gen = _build_generator(equations, name, states, inputs, params, digest)
        gen.key = digest
        write_once(path, gen.source())
    module_name = f"_nmpc_gym_generated_{name}_{digest}"
    module = sys.modules.get(module_name) or import_file(path, module_name)
    if (getattr(module, "KEY", None) != digest or module.STATE_NAMES != states
            or module.INPUT_NAMES != inputs or module.PARAM_NAMES != params):
        raise ValueError(f"the generated module {path} does not belong to these equations; "
                         f"delete it to regenerate")
    kernels = PlantKernels(
        rhs=module.rhs, rhs_jac=module.rhs_jac, step=module.step, track=module.track,
        measure=module.measure, penalty=module.penalty,
        friction_acting=module.friction_acting, status=module.status)
    plant = GeneratedPlant(
        name=name, params_cls=params_cls, state_names=states, input_names=inputs,
        param_names=params,
        output_names=module.OUTPUT_NAMES, tracked_names=module.TRACKED_NAMES,
        termination_reasons=module.TERMINATION_REASONS, n_penalty=module.N_PENALTY,
        work_size=module.WORK_SIZE, kernels=kernels, module=module, path=path,
        equations=equations, version=version)
    _GENERATED[name] = plant
    return plant
