"""Code generation: sympy model → small numba kernels, cached on disk by the spec's kernel hash.

For a :class:`SymbolicSystem` we generate f, ∂f/∂x, ∂f/∂θ, the directional derivatives of both
along a vector v (the off-diagonal block of the exact block-triangular sensitivity Jacobian), h and
∂h/∂x, ∂h/∂θ. Each kernel is a module-level ``@njit(signature, cache=True)`` function in a generated
file under the kernel cache directory, so a new model variant compiles only these small kernels
and a model seen before loads them from numba's cache.

Two representations (``IGBT_KERNEL_BACKEND``, default ``"ir"``): ``"ir"`` lowers each kernel's
straight-line source to LLVM IR in one go (:mod:`igbt_core.simulate._straightline`) and
differentiates ∂f/∂x, ∂f/∂θ along v in forward mode over their CSE-d program; ``"numba"`` is the
previous path (numba types every statement; directional derivatives as whole second-derivative
expressions), kept as the benchmark's baseline and as the fallback for source outside the IR
subset.
"""

from __future__ import annotations

import hashlib
import importlib.util
import itertools
import os
import sys
import threading
from pathlib import Path
from types import ModuleType
from typing import Any

import sympy as sp
from sympy.printing.pycode import PythonCodePrinter

from igbt_core.models.symbolic import SymbolicSystem

__all__ = ["BACKENDS", "CompiledModel", "compile_system", "generate_source", "kernel_backend", "kernel_cache_dir"]

_CODEGEN_VERSION = "4"
#: identifiers the generated kernels use themselves (arguments, modules, builtins): a model name
#: among them is renamed to ``_<name>`` in the kernels (model names never start with ``_``)
_KERNEL_NAMES = frozenset({
    "x", "p", "w", "v", "dx", "J", "Jp", "DJ", "DJp", "y", "Hx", "Hp", "math", "njit", "range", "float",
    "SIG_RHS", "SIG_JAC", "SIG_JACP", "SIG_DJAC", "SIG_OUT", "SIG_DOUT",
})
#: numba options of every kernel. ``error_model="numpy"``: a division by zero (an experiment with
#: ``V = 0``) gives inf/nan, which the integrator reports as a status, instead of a Python exception
#: that numba cannot raise through a first-class function call: it printed "Exception ignored in:
#: '<numba.core.cpu.CPUContext>' … ZeroDivisionError" on every call and left the output unwritten.
_NJIT_OPTIONS = 'cache=True, nogil=True, error_model="numpy"'
#: kernel representations (:func:`generate_source`); ``IGBT_KERNEL_BACKEND`` picks one, default "ir"
BACKENDS = ("ir", "numba")
_LOCK = threading.Lock()
_LOADED: dict[str, CompiledModel] = {}


def kernel_cache_dir() -> Path:
    """Where generated kernel sources live (``IGBT_CACHE_DIR`` or ``~/.cache/igbt``)."""
    root = Path(os.environ.get("IGBT_CACHE_DIR", Path.home() / ".cache" / "igbt"))
    path = root / "kernels"
    path.mkdir(parents=True, exist_ok=True)
    return path


class CompiledModel:
    """Compiled kernels of one model plus the dimensions the integrator needs.

    The state kernels (f, ∂f/∂x, h) are compiled at once; the sensitivity kernels are compiled
    on first use or ahead of it in a background thread (:meth:`prefetch_sensitivities`), so a
    new model variant can start screening while they compile.
    """

    def __init__(self, system: SymbolicSystem, key: str, module: ModuleType, backend: str = "ir") -> None:
        from igbt_core.simulate._kernel import Kernel
        from igbt_core.simulate._signatures import SIG_JAC, SIG_OUT, SIG_RHS

        self.system = system
        self.key = key
        self.backend = backend
        self.rhs = Kernel(module.rhs, SIG_RHS)
        self.jac = Kernel(module.jac, SIG_JAC)
        self.out = Kernel(module.out, SIG_OUT)
        self.nonnegative = system.nonnegative
        self._sens: tuple[Any, Any, Any] | None = None
        self._sens_lock = threading.Lock()
        self._prefetch: threading.Thread | None = None

    def sensitivity_kernels(self) -> tuple[Any, Any, Any]:
        """(jacp, djac, dout), generated and compiled on first call (thread-safe)."""
        from igbt_core.simulate._kernel import Kernel
        from igbt_core.simulate._signatures import SIG_DJAC, SIG_DOUT, SIG_JACP

        with self._sens_lock:
            if self._sens is None:
                mod = _load_part(self.system, self.key, "sens", self.backend)
                self._sens = (Kernel(mod.jacp, SIG_JACP), Kernel(mod.djac, SIG_DJAC), Kernel(mod.dout, SIG_DOUT))
            return self._sens

    def prefetch_sensitivities(self) -> None:
        """Start compiling the sensitivity kernels in the background (returns at once)."""
        if self._sens is None and self._prefetch is None:
            self._prefetch = threading.Thread(target=self.sensitivity_kernels, daemon=True)
            self._prefetch.start()

    @property
    def nx(self) -> int:
        return len(self.system.states)

    @property
    def np(self) -> int:
        return len(self.system.parameters)

    @property
    def nw(self) -> int:
        return len(self.system.exogenous)

    @property
    def ny(self) -> int:
        return len(self.system.outputs)


class _Printer(PythonCodePrinter):
    """Python printer emitting numba-friendly code (math.*, ternaries, builtins min/max)."""

    def _print_Min(self, expr: sp.Min) -> str:
        return "min(" + ", ".join(self._print(a) for a in expr.args) + ")"

    def _print_Max(self, expr: sp.Max) -> str:
        return "max(" + ", ".join(self._print(a) for a in expr.args) + ")"

    def _print_Abs(self, expr: sp.Abs) -> str:
        return f"abs({self._print(expr.args[0])})"

    def _print_Heaviside(self, expr: sp.Heaviside) -> str:
        return f"(1.0 if ({self._print(expr.args[0])}) > 0 else 0.0)"

    def _print_sign(self, expr: sp.sign) -> str:
        a = self._print(expr.args[0])
        return f"(1.0 if ({a}) > 0 else (-1.0 if ({a}) < 0 else 0.0))"

    def _print_Rational(self, expr: sp.Rational) -> str:
        if expr.q == 1:
            return f"{float(expr.p)!r}"
        return f"({float(expr.p)!r}/{float(expr.q)!r})"

    def _print_Integer(self, expr: sp.Integer) -> str:
        return f"{float(expr)!r}"

    def _print_Pow(self, expr: sp.Pow, rational: bool = False) -> str:
        base, exp = expr.args
        if exp.is_Integer and 1 <= abs(int(exp)) <= 4:
            b = self.parenthesize(base, 100)  # always parenthesise the base
            prod = "*".join([f"({b})"] * abs(int(exp)))
            return f"({prod})" if int(exp) > 0 else f"(1.0/({prod}))"
        if exp == sp.Rational(1, 2):
            return f"math.sqrt({self._print(base)})"
        return super()._print_Pow(expr, rational=rational)


def _assignments(exprs: list[tuple[str, sp.Expr]], printer: _Printer, indent: str) -> list[str]:
    """CSE the expressions and print ``target = value`` lines."""
    if not exprs:
        return [indent + "pass"]
    targets = [t for t, _ in exprs]
    values = [e for _, e in exprs]
    repl, reduced = sp.cse(values, symbols=sp.numbered_symbols("_t"), optimizations=None, order="none")
    lines = []
    for sym, val in repl:
        lines.append(f"{indent}{sym} = {printer.doprint(val)}")
    for target, val in zip(targets, reduced, strict=True):
        lines.append(f"{indent}{target} = {printer.doprint(val)}")
    return lines


def generate_source(system: SymbolicSystem, key: str, part: str = "states", backend: str = "numba") -> str:
    """The Python source of one kernel module for ``system``.

    ``part="states"``: f, ∂f/∂x, h (all a state-only simulation needs); ``part="sens"``: ∂f/∂θ,
    the directional derivatives of ∂f/∂x and ∂f/∂θ, ∂h/∂x and ∂h/∂θ (forward sensitivities).
    ``backend="numba"``: each kernel is an ``@njit`` function numba types statement by statement;
    ``"ir"``: the same kernel source lowered to LLVM IR in one go (:mod:`._straightline`) inside a
    one-line ``@njit`` wrapper — same operations, compiled several times faster. Raises
    :class:`~igbt_core.simulate._straightline.UnsupportedKernelError` when ``"ir"`` cannot lower a kernel.
    """
    if part not in ("states", "sens"):
        raise ValueError("part must be 'states' or 'sens'")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}")
    printer = _Printer({"fully_qualified_modules": True, "standard": "python3"})
    rename = _renamed(system)
    xs, ps, ws = (tuple(rename.get(s, s) for s in group) for group in (system.states, system.parameters,
                                                                       system.exogenous))
    nx, n_p, ny = len(xs), len(ps), len(system.outputs)
    v = sp.symbols(f"_v0:{nx}", real=True) if nx else ()
    f = [sp.expand_power_base(e.xreplace(rename), force=False) for e in system.rhs]
    h = [e.xreplace(rename) for e in system.outputs]

    def unpack(with_v: bool = False) -> list[str]:
        lines = [f"    {s.name} = x[{i}]" for i, s in enumerate(xs)]
        lines += [f"    {s.name} = p[{i}]" for i, s in enumerate(ps)]
        lines += [f"    {s.name} = w[{i}]" for i, s in enumerate(ws)]
        if with_v:
            lines += [f"    {s.name} = v[{i}]" for i, s in enumerate(v)]
        return lines

    def dense(name: str, rows: list[list[sp.Expr]]) -> list[tuple[str, sp.Expr]]:
        return [(f"{name}[{i}, {j}]", e) for i, row in enumerate(rows) for j, e in enumerate(row) if e != 0]

    def zero(name: str, rows: int, cols: int) -> list[str]:
        if rows == 0 or cols == 0:
            return []
        return [
            f"    for _i in range({rows}):",
            f"        for _j in range({cols}):",
            f"            {name}[_i, _j] = 0.0",
        ]

    ind = "    "
    head = [
        f"# generated by igbt_core.simulate.codegen v{_CODEGEN_VERSION} for model {system.name!r} ({key}, {part});"
        " do not edit",
        "import math",
        "from numba import njit",
        "from igbt_core.simulate._signatures import SIG_RHS, SIG_JAC, SIG_JACP, SIG_DJAC, SIG_OUT, SIG_DOUT",
        "",
        "",
    ]
    jac = [[_diff(f[i], xs[j]) for j in range(nx)] for i in range(nx)]
    if part == "states":
        body = [
            f"@njit(SIG_RHS, {_NJIT_OPTIONS})",
            "def rhs(x, p, w, dx):",
            *unpack(),
            *_assignments([(f"dx[{i}]", e) for i, e in enumerate(f)], printer, ind),
            "",
            "",
            f"@njit(SIG_JAC, {_NJIT_OPTIONS})",
            "def jac(x, p, w, J):",
            *unpack(),
            *zero("J", nx, nx),
            *_assignments(dense("J", jac), printer, ind),
            "",
            "",
            f"@njit(SIG_OUT, {_NJIT_OPTIONS})",
            "def out(x, p, w, y):",
            *unpack(),
            *_assignments([(f"y[{i}]", e) for i, e in enumerate(h)], printer, ind),
            "",
        ]
        return _render("\n".join(head + body), backend)
    jacp = [[_diff(f[i], ps[j]) for j in range(n_p)] for i in range(nx)]
    if backend == "numba":  # the v4 kernels: directional derivatives as sums of second derivatives
        directional = _assignments(_symbolic_directional(jac, jacp, xs, v), printer, ind)
    else:
        directional = _tangent_assignments(dense("DJ", jac) + dense("DJp", jacp), xs, v, printer, ind)
    hx = [[_diff(h[i], xs[j]) for j in range(nx)] for i in range(ny)]
    hp = [[_diff(h[i], ps[j]) for j in range(n_p)] for i in range(ny)]
    body = [
        f"@njit(SIG_JACP, {_NJIT_OPTIONS})",
        "def jacp(x, p, w, Jp):",
        *unpack(),
        *zero("Jp", nx, n_p),
        *_assignments(dense("Jp", jacp), printer, ind),
        "",
        "",
        f"@njit(SIG_DJAC, {_NJIT_OPTIONS})",
        "def djac(x, p, w, v, DJ, DJp):",
        *unpack(with_v=True),
        *zero("DJ", nx, nx),
        *zero("DJp", nx, n_p),
        *directional,
        "",
        "",
        f"@njit(SIG_DOUT, {_NJIT_OPTIONS})",
        "def dout(x, p, w, Hx, Hp):",
        *unpack(),
        *zero("Hx", ny, nx),
        *zero("Hp", ny, n_p),
        *_assignments(dense("Hx", hx) + dense("Hp", hp), printer, ind),
        "",
    ]
    return _render("\n".join(head + body), backend)


def _symbolic_directional(
    jac: list[list[sp.Expr]], jacp: list[list[sp.Expr]], xs: tuple[sp.Symbol, ...], v: tuple[sp.Symbol, ...]
) -> list[tuple[str, sp.Expr]]:
    """(DJ[v])_il = Σ_k ∂J_il/∂x_k v_k and the same for Jp, as whole expressions (CSE-d afterwards)."""
    nx = len(xs)
    out = []
    for name, rows in (("DJ", jac), ("DJp", jacp)):
        for i, row in enumerate(rows):
            for j, e in enumerate(row):
                d = sum((_diff(e, xs[k]) * v[k] for k in range(nx)), sp.Integer(0))
                if d != 0:
                    out.append((f"{name}[{i}, {j}]", d))
    return out


def _tangent_assignments(
    exprs: list[tuple[str, sp.Expr]],
    xs: tuple[sp.Symbol, ...],
    v: tuple[sp.Symbol, ...],
    printer: _Printer,
    indent: str,
) -> list[str]:
    """``target = d/dε expr(x + ε v)`` lines: forward-mode differentiation of the CSE-d program of
    ``exprs`` (each ``_s = …`` line gets its tangent ``_d… = Σ ∂(…)/∂s · ds``), so the directional
    derivatives of ∂f/∂x and ∂f/∂θ cost a few small derivatives per line instead of every second
    derivative of f expanded and CSE-d again. Same values as :func:`_symbolic_directional` up to rounding."""
    if not exprs:
        return [indent + "pass"]
    repl, reduced = sp.cse(
        [e for _, e in exprs], symbols=sp.numbered_symbols("_s", real=True), optimizations=None, order="none"
    )
    tangent: dict[sp.Symbol, sp.Expr] = dict(zip(xs, v, strict=True))
    dsyms = sp.numbered_symbols("_d", real=True)
    lines = []

    def differential(e: sp.Expr) -> sp.Expr:
        terms = [_diff(e, s) * tangent[s] for s in sorted(e.free_symbols & tangent.keys(), key=str)]
        return sp.Add(*terms) if terms else sp.S.Zero

    for sym, val in repl:
        lines.append(f"{indent}{sym} = {printer.doprint(val)}")
        d = differential(val)
        if d != 0:
            dsym = next(dsyms)
            lines.append(f"{indent}{dsym} = {printer.doprint(d)}")
            tangent[sym] = dsym
    for (target, _), val in zip(exprs, reduced, strict=True):
        d = differential(val)
        if d != 0:
            lines.append(f"{indent}{target} = {printer.doprint(d)}")
    return lines


def _render(source: str, backend: str) -> str:
    """A ``"numba"`` kernel module as is, or (``"ir"``) with each kernel a straight-line IR intrinsic
    called from an ``@njit`` wrapper with the same decorator and arguments."""
    if backend == "numba":
        return source
    from igbt_core.simulate._straightline import parse_kernel

    lines = source.split("\n")
    starts = [i for i, line in enumerate(lines) if line.startswith("@njit(")] + [len(lines)]
    out = [*lines[: starts[0]], "from igbt_core.simulate._straightline import straight_line", "", ""]
    for a, b in itertools.pairwise(starts):
        decorator, definition = lines[a], lines[a + 1]
        source = "\n".join(lines[a + 1 : b]).rstrip() + "\n"
        fn = parse_kernel(source)  # raises UnsupportedKernelError before anything is written
        args = ", ".join(arg.arg for arg in fn.args.args)
        sig = decorator[len("@njit(") : decorator.index(",")]
        out += [
            f"_{fn.name}_body = straight_line({source!r}, {sig})",
            "",
            "",
            decorator,
            definition,
            f"    _{fn.name}_body({args})",
            "",
            "",
        ]
    return "\n".join(out).rstrip() + "\n"


def _diff(expr: sp.Expr, symbol: sp.Symbol) -> sp.Expr:
    """∂expr/∂symbol almost everywhere: ``abs``, ``min`` and ``max`` are piecewise smooth, their first
    derivatives are ``sign``/``Heaviside`` (printed as comparisons) and the ``DiracDelta`` of their
    second derivatives — zero except on the switching surface, a set of measure zero — is dropped.
    The forward sensitivities and Jacobians are then those of the smooth branch the state is on."""
    d = sp.diff(expr, symbol)
    # sympy leaves d sign(u)/dx unevaluated when it cannot prove u real (u = 5 - m_S/V: V may be 0)
    pending = {a: _ae_derivative(a) for a in d.atoms(sp.Derivative)}
    if pending:
        d = d.xreplace(pending)
    deltas = d.atoms(sp.DiracDelta)
    return d.xreplace(dict.fromkeys(deltas, sp.S.Zero)) if deltas else d


def _ae_derivative(derivative: sp.Derivative) -> sp.Expr:
    """An unevaluated first derivative of a piecewise function, almost everywhere."""
    g, (symbol, order) = derivative.expr, derivative.variable_count[0]
    if len(derivative.variable_count) == 1 and order == 1:
        if isinstance(g, sp.sign | sp.Heaviside | sp.DiracDelta):
            return sp.S.Zero
        if isinstance(g, sp.Abs):
            return sp.sign(g.args[0]) * _diff(g.args[0], symbol)
    raise ValueError(f"cannot differentiate {derivative} for the sensitivity kernels")


def _renamed(system: SymbolicSystem) -> dict[sp.Symbol, sp.Symbol]:
    """Symbols whose names the kernels use themselves (e.g. a state ``x``) → ``_<name>``."""
    symbols = system.states + system.parameters + system.exogenous
    return {s: sp.Symbol(f"_{s.name}", real=True) for s in symbols if s.name in _KERNEL_NAMES}


def _system_key(system: SymbolicSystem) -> str:
    parts = [
        _CODEGEN_VERSION,
        repr([s.name for s in system.states]),
        repr([s.name for s in system.parameters]),
        repr([s.name for s in system.exogenous]),
        repr([sp.srepr(e) for e in system.rhs]),
        repr([sp.srepr(e) for e in system.outputs]),
    ]
    if _renamed(system):  # such kernels were generated without renaming before: never reuse those files
        parts.append("renamed")
    if system.volume is not None:  # the withdrawal layout is part of the CompiledModel's system
        parts.append(repr((system.volume, system.intensive)))
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:20]


def _load_module(path: Path, name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:  # pragma: no cover - path is ours
        raise ImportError(f"cannot load generated kernels from {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def kernel_backend() -> str:
    """The kernel representation new kernels are generated in: ``IGBT_KERNEL_BACKEND`` or ``"ir"``."""
    backend = os.environ.get("IGBT_KERNEL_BACKEND", "ir")
    if backend not in BACKENDS:
        raise ValueError(f"IGBT_KERNEL_BACKEND must be one of {', '.join(BACKENDS)}, not {backend!r}")
    return backend


def _load_part(system: SymbolicSystem, key: str, part: str, backend: str) -> ModuleType:
    """The kernel module of one part, generated on first use (in ``backend``, or ``"numba"`` when the
    straight-line lowering does not support the model's source, e.g. a function outside it)."""
    from igbt_core.simulate._straightline import UnsupportedKernelError

    backends = [backend]
    if backend != "numba":
        backends.append("numba")
    for backend in backends:
        suffix = "" if backend == "numba" else f"_{backend}"  # the numba files keep their v4 names
        name = f"igbt_kernels_{key}_{part}{suffix}"
        path = kernel_cache_dir() / f"{name}.py"
        if not path.exists():
            try:
                source = generate_source(system, key, part, backend)
            except UnsupportedKernelError:
                continue
            tmp = path.with_suffix(f".{os.getpid()}.{threading.get_ident()}.tmp")
            tmp.write_text(source)
            os.replace(tmp, path)  # atomic: concurrent processes never see a partial file
        return _load_module(path, name)
    raise AssertionError("the numba backend lowers every kernel")  # pragma: no cover


def compile_system(system: SymbolicSystem, backend: str | None = None) -> CompiledModel:
    """Generate (or reuse) and compile the kernels of ``system``; cached in memory and on disk.
    ``backend``: one of :data:`BACKENDS` (default :func:`kernel_backend`)."""
    key = _system_key(system)
    backend = backend or kernel_backend()
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}")
    with _LOCK:
        cached = _LOADED.get(key + backend)
        if cached is not None:
            return cached
        model = CompiledModel(system, key, _load_part(system, key, "states", backend), backend)
        _LOADED[key + backend] = model
        return model
