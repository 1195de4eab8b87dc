"""Generate ``nmpc_gym/plants/crane/_generated.py`` from the 2D crane equations.

The crane model of Section 3 of the paper needs the load position as a function of the
rope lengths, its first and second derivatives (eq. 15), the matrices ``A(L)`` and
``b(L, dL)`` of eq. (16), and, for the NMPC, their derivatives once more. The flatness
planner needs the map (8) from the load position and acceleration to the rope lengths
and its first and second derivatives. The equations are the sympy expressions of
:mod:`nmpc_gym.plants.crane.equations` (which the CasADi reference solver converts too);
this script differentiates them and writes them out as plain, numba-compilable scalar code
after common subexpression elimination, printed by the printer of the generic generator
:mod:`nmpc_gym.plants.symbolic`.

The crane keeps this specialised script rather than being a
:func:`~nmpc_gym.plants.symbolic.generate_plant` user: besides the dynamics it generates the
load kinematics of eq. (15) for the fused ``observe`` kernel and the flatness map (8) with
its second derivatives for the reference planner, and it writes its blocks into one flat
work array whose layout the hand-tuned kernels of :mod:`nmpc_gym.plants.crane.model` read
(the ``A ddL = b - u`` solve by the adjugate, with ``dA/dL`` and ``db/dL`` for the exact
Jacobian). The generic generator's mechanical form (``mass_matrix``/``forces``) computes
the same structure, ``M^-1 (dF/dx - dM/dx a)``, for any plant.

Usage::

    python scripts/generate_crane_model.py           # rewrite the generated module
    python scripts/generate_crane_model.py --check   # exit 1 if the file is out of date

The output is deterministic: the script pins ``PYTHONHASHSEED`` (sympy's internal ordering
can depend on string hashing) and writes only data derived from the equations, so that a
re-run with the same sympy version reproduces the file byte for byte.
"""

from __future__ import annotations

import argparse
import itertools
import os
import subprocess
import sys
from pathlib import Path

import sympy as sp

ROOT = Path(__file__).resolve().parents[1]
# the equations of the source tree this script writes into (installed or not)
sys.path.insert(0, str(ROOT))

from nmpc_gym.plants.crane.equations import (  # noqa: E402  (the equations, in the package)
    crane_dynamics_expressions,
    crane_flatness_expressions,
    crane_symbols,
)
from nmpc_gym.plants.symbolic_codegen import numba_code  # noqa: E402  (the generator's printer)

TARGET = ROOT / "nmpc_gym" / "plants" / "crane" / "_generated.py"
COMMAND = "python scripts/generate_crane_model.py"


# --------------------------------------------------------------------------------------
# Code emission
# --------------------------------------------------------------------------------------
def _code(expr: sp.Expr) -> str:
    return numba_code(expr)


class _Function:
    """One generated njit function: inputs unpacked from arrays, outputs arrays/scalars."""

    def __init__(
        self,
        name: str,
        signature: str,
        doc: str,
        unpack: list[tuple[sp.Symbol, str]],
        into: bool = False,
        flat: dict[str, int] | None = None,
    ):
        """``into=True``: the array outputs are arguments that are overwritten (no
        allocation; for the simulator's inner loop), and nothing is returned; every entry
        is written, zeros included, one by one (a slice fill would make a view, whose
        reference counting costs more than these functions' arithmetic). ``flat``: the
        outputs are blocks of the one argument ``w`` instead, C order, at these
        offsets."""
        self.into = into or flat is not None
        self.flat = flat
        self.name = name
        self.signature = signature
        self.doc = doc
        self.unpack = unpack
        self.outputs: list[tuple[str, tuple[int, ...], dict[tuple[int, ...], sp.Expr]]] = []
        self.aliases: list[tuple[str, tuple[int, ...], tuple[int, ...]]] = []

    def add(self, name: str, shape: tuple[int, ...], entries: dict[tuple[int, ...], sp.Expr]):
        self.outputs.append((name, shape, entries))

    def mirror(self, name: str, dst: tuple[int, ...], src: tuple[int, ...]):
        self.aliases.append((name, dst, src))

    def emit(self) -> str:
        keys: list[tuple[int, tuple[int, ...]]] = []
        exprs: list[sp.Expr] = []
        for i, (_, _, entries) in enumerate(self.outputs):
            for idx, e in entries.items():
                keys.append((i, idx))
                exprs.append(e)
        replacements, reduced = sp.cse(
            exprs, symbols=sp.numbered_symbols("t"), order="canonical"
        )
        used = set()
        for _, e in replacements:
            used |= e.free_symbols
        for e in reduced:
            used |= e.free_symbols
        lines = [
            "@njit(cache=True, no_cfunc_wrapper=True)",
            f"def {self.name}({self.signature}):",
            f'    """{self.doc}"""',
        ]
        for sym, source in self.unpack:
            if sym in used:
                lines.append(f"    {sym.name} = {source}")
        for sym, e in replacements:
            lines.append(f"    {sym.name} = {_code(e)}")
        if not self.into:
            for name, shape, _ in self.outputs:
                if shape:
                    lines.append(f"    {name} = np.zeros({shape!r})")
        scalars: dict[str, str] = {}
        values: dict[int, dict[tuple[int, ...], sp.Expr]] = {}
        for (i, idx), e in zip(keys, reduced, strict=True):
            values.setdefault(i, {})[idx] = e
        for i, (name, shape, _) in enumerate(self.outputs):
            if not shape:
                scalars[name] = _code(values[i][()])
                continue
            # every entry in C order; zeros only where the output is not freshly zeroed
            for idx in itertools.product(*(range(n) for n in shape)):
                e = values.get(i, {}).get(idx, 0)
                if e == 0 and not self.into:
                    continue
                value = "0.0" if e == 0 else _code(e)
                lines.append(f"    {self._target(name, shape, idx)} = {value}")
        shapes = {name: shape for name, shape, _ in self.outputs}
        for name, dst, src in self.aliases:
            lines.append(f"    {self._target(name, shapes[name], dst)} = "
                         f"{self._target(name, shapes[name], src)}")
        if not self.into:
            result = ", ".join(scalars.get(name, name) for name, _, _ in self.outputs)
            lines.append(f"    return {result}")
        return "\n".join(lines) + "\n"

    def _target(self, name: str, shape: tuple[int, ...], idx: tuple[int, ...]) -> str:
        if self.flat is None:
            return f"{name}[{', '.join(str(j) for j in idx)}]"
        k = 0
        for n, j in zip(shape, idx, strict=True):  # C order
            k = k * n + j
        return f"w[{self.flat[name] + k}]"


def _unpack_state_params() -> list[tuple[sp.Symbol, str]]:
    s = crane_symbols()
    out = [(sym, f"x[{i}]") for i, sym in enumerate(s.states)]
    out += [(sym, f"p[{i}]") for i, sym in enumerate(s.params)]
    return out


def _entries(mat: sp.Matrix) -> dict[tuple[int, ...], sp.Expr]:
    return {(i, j): mat[i, j] for i in range(mat.rows) for j in range(mat.cols)}


#: Where :func:`gen_A_b_derivatives_into` writes its blocks in the work array.
DERIVATIVE_LAYOUT = (("A", 0), ("dA", 9), ("db_dL", 36), ("db_ddL", 45), ("b", 54))
#: Offsets of the flatness jet's outputs in ``gen_flat_jet_into``'s work array (67 floats).
FLAT_JET_LAYOUT = (("val", 0), ("jac", 7), ("hess", 19))


def build_functions() -> list[_Function]:
    s = crane_symbols()
    LENGTHS, RATES, PARAMS = s.lengths, s.rates, s.params
    geo, A, b = crane_dynamics_expressions()
    funcs = []

    f = _Function(
        "gen_kinematics",
        "x, p",
        "Load kinematics at state ``x`` (6,), params ``p`` (9,).\n\n"
        "    Returns ``pos`` (2,) = (x, z) of eq. (13), ``jac`` (2, 3) = d(x, z)/dL,\n"
        "    ``quad`` (2,) = dL^T D^2(x, z) dL of eq. (15), and ``ang`` (4,) =\n"
        "    (theta, gamma, beta, cos gamma).\n    ",
        _unpack_state_params(),
    )
    f.add("pos", (2,), {(0,): geo["x"], (1,): geo["z"]})
    f.add("jac", (2, 3), _entries(sp.Matrix.vstack(geo["dx"], geo["dz"])))
    f.add("quad", (2,), {(0,): geo["qx"], (1,): geo["qz"]})
    f.add(
        "ang",
        (4,),
        {(0,): geo["theta"], (1,): geo["gamma"], (2,): geo["beta"], (3,): geo["cos_gamma"]},
    )
    funcs.append(f)

    f = _Function(
        "gen_position_into",
        "x, p, w, pos, jac",
        "Load position ``pos`` (2,) of eq. (13) and its Jacobian in the state ``jac`` (2, 6)\n"
        "    (``d(x, z)/dL``, zero in the rates), written into the given arrays: the crane's\n"
        "    tracked-output kernel (``w``, the work array of that signature, is not used).\n    ",
        _unpack_state_params(),
        into=True,
    )
    f.add("pos", (2,), {(0,): geo["x"], (1,): geo["z"]})
    f.add("jac", (2, 6), _entries(sp.Matrix.vstack(geo["dx"], geo["dz"])))
    funcs.append(f)

    f = _Function(
        "gen_A_b_into",
        "x, p, w",
        "Like :func:`gen_A_b`, writing into the work array ``w`` (at least 57 floats, the\n"
        "    layout of :func:`gen_A_b_derivatives_into`): ``A`` at ``w[0:9]`` (C order), ``b``\n"
        "    at ``w[54:57]``.\n    ",
        _unpack_state_params(),
        flat={k: o for k, o in DERIVATIVE_LAYOUT if k in ("A", "b")},
    )
    f.add("A", (3, 3), _entries(A))
    f.add("b", (3,), {(i,): b[i] for i in range(3)})
    funcs.append(f)

    f = _Function(
        "gen_A_b_derivatives_into",
        "x, p, w",
        "Like :func:`gen_A_b_derivatives`, writing into the work array ``w`` (at least\n"
        "    57 floats, C order): ``A`` at ``w[0:9]``, ``dA`` at ``w[9:36]``, ``db_dL`` at\n"
        "    ``w[36:45]``, ``db_ddL`` at ``w[45:54]``, ``b`` at ``w[54:57]``.\n    ",
        _unpack_state_params(),
        flat=dict(DERIVATIVE_LAYOUT),
    )
    f.add("A", (3, 3), _entries(A))
    f.add("b", (3,), {(i,): b[i] for i in range(3)})
    f.add(
        "dA",
        (3, 3, 3),
        {
            (j, r, c): sp.diff(A[r, c], LENGTHS[j])
            for j in range(3)
            for r in range(3)
            for c in range(3)
        },
    )
    f.add("db_dL", (3, 3), _entries(b.jacobian(LENGTHS)))
    f.add("db_ddL", (3, 3), _entries(b.jacobian(RATES)))
    funcs.append(f)

    vals, w = crane_flatness_expressions()
    f = _Function(
        "gen_flat_jet_into",
        "X, Z, Xdd, Zdd, p, w",
        "Flatness map (8) at load position (X, Z) and acceleration (Xdd, Zdd), params ``p``,\n"
        "    written into the work array ``w`` (at least 67 floats, C order): ``val`` (7,) =\n"
        "    (L1, L2, L3, theta, gamma, beta, d) at ``w[0:7]``, ``jac`` (3, 4) =\n"
        "    d(L1, L2, L3)/d(X, Z, Xdd, Zdd) at ``w[7:19]`` and ``hess`` (3, 4, 4), the second\n"
        "    derivatives, at ``w[19:67]``.\n    ",
        [(sym, sym.name) for sym in w] + [(sym, f"p[{i}]") for i, sym in enumerate(PARAMS)],
        flat=dict(FLAT_JET_LAYOUT),
    )
    lengths = sp.Matrix(vals[:3])
    f.add("val", (7,), {(i,): v for i, v in enumerate(vals)})
    jac = lengths.jacobian(w)
    f.add("jac", (3, 4), _entries(jac))
    hess = {}
    for i in range(3):
        for a in range(4):
            for c in range(a, 4):
                hess[(i, a, c)] = sp.diff(jac[i, a], w[c])
                if c != a:
                    f.mirror("hess", (i, c, a), (i, a, c))
    f.add("hess", (3, 4, 4), hess)
    funcs.append(f)
    return funcs


HEADER = '''\
# ruff: noqa: E501
"""GENERATED FILE - DO NOT EDIT.

Generated by ``{command}`` (sympy {sympy_version}) from the crane equations (8), (12)-(16)
of the paper; re-run that command after changing the equations. Parameters ``p`` are
packed as ``CraneParams.as_array()``: (alpha, k, l, J1, J2, rho1, rho2, m, g); states ``x``
as (L1, L2, L3, dL1, dL2, dL3).
"""

import math

import numpy as np
from numba import njit

SYMPY_VERSION = "{sympy_version}"
'''


#: Allocating forms of the ``*_into`` functions (for tests and non-critical callers).
WRAPPERS = '''

@njit(cache=True, no_cfunc_wrapper=True)
def gen_A_b(x, p):
    """``A`` (3, 3) and ``b`` (3,) of eq. (16) at state ``x`` (6,), params ``p`` (9,).
    """
    w = np.empty(57)
    gen_A_b_into(x, p, w)
    return w[0:9].reshape((3, 3)).copy(), w[54:57].copy()


@njit(cache=True, no_cfunc_wrapper=True)
def gen_flat_jet(X, Z, Xdd, Zdd, p):
    """Flatness map (8) at load position (X, Z) and acceleration (Xdd, Zdd), params ``p``.

    Returns ``val`` (7,) = (L1, L2, L3, theta, gamma, beta, d), ``jac`` (3, 4) =
    d(L1, L2, L3)/d(X, Z, Xdd, Zdd) and ``hess`` (3, 4, 4), the second derivatives.
    """
    w = np.empty(67)
    gen_flat_jet_into(X, Z, Xdd, Zdd, p, w)
    return w[0:7].copy(), w[7:19].reshape((3, 4)).copy(), w[19:67].reshape((3, 4, 4)).copy()


@njit(cache=True, no_cfunc_wrapper=True)
def gen_A_b_derivatives(x, p):
    """``A``, ``b`` of eq. (16) and their derivatives at state ``x`` (6,), params ``p``.

    Returns ``A`` (3, 3), ``b`` (3,), ``dA`` (3, 3, 3) with ``dA[j] = dA/dL_j``,
    ``db_dL`` (3, 3) with ``db_dL[i, j] = db_i/dL_j`` and ``db_ddL`` (3, 3) with
    ``db_ddL[i, j] = db_i/d(dL_j)``.
    """
    w = np.empty(57)
    gen_A_b_derivatives_into(x, p, w)
    return (w[0:9].reshape((3, 3)).copy(), w[54:57].copy(), w[9:36].reshape((3, 3, 3)).copy(),
            w[36:45].reshape((3, 3)).copy(), w[45:54].reshape((3, 3)).copy())
'''


def generate() -> str:
    """The full text of the generated module."""
    parts = [HEADER.format(command=COMMAND, sympy_version=sp.__version__)]
    for f in build_functions():
        parts.append("\n\n" + f.emit())
    parts.append(WRAPPERS)
    return "".join(parts)


def _ensure_hash_seed() -> None:
    if os.environ.get("PYTHONHASHSEED") != "0":
        env = dict(os.environ, PYTHONHASHSEED="0")
        sys.exit(subprocess.call([sys.executable, *sys.argv], env=env))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare with the file")
    parser.add_argument("--stdout", action="store_true", help="print instead of writing")
    args = parser.parse_args(argv)
    text = generate()
    if args.stdout:
        sys.stdout.write(text)
        return 0
    if args.check:
        current = TARGET.read_text() if TARGET.exists() else ""
        if current != text:
            print(f"{TARGET.relative_to(ROOT)} is out of date; run {COMMAND}")
            return 1
        return 0
    TARGET.write_text(text)
    print(f"wrote {TARGET.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    _ensure_hash_seed()
    sys.exit(main())
