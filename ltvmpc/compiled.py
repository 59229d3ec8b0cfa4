"""Per-step QP data evaluated by one compiled CasADi function instead of NumPy.

For a model with a symbolic discrete step (:meth:`~ltvmpc.models.Model.step_symbolic`, by default the Euler step
of :meth:`~ltvmpc.models.Model.f_symbolic`) and :meth:`~ltvmpc.models.Model.constraints_symbolic` for its path
rows, the whole
per-step work of :meth:`LTVMPC.step` before the solve - the linearisation of the dynamics and path rows along
the trajectory, as :class:`~ltvmpc.stages.StageData` (or the whole condensed QP) - is one CasADi ``SX``
function with exact derivatives, built once per controller. Each step calls it through CasADi's
zero-copy function buffer, which writes straight into NumPy arrays: about a microsecond of call overhead
instead of the 60-100 us that the same arithmetic costs as a few dozen small NumPy operations.

With ``jit=True`` (``LTVMPC(evaluation="jit")``) the function is also generated as C code and compiled to a
shared library with the system's C compiler (cached on disk by the hash of the code, see :func:`jit_compile`);
the stage function is then one stage's code in a loop over the horizon, which evaluates it about 5x faster
than CasADi's virtual machine (``python examples/riccati_checks.py --jit``).

The NumPy path (:func:`~ltvmpc.stages.linearize_stages` + :meth:`Condensed.build`) stays the
reference: the compiled values are checked against it once at construction, at a random point (a model
whose ``linearize_all`` disagrees with its symbolic dynamics is refused with a :class:`ModelError`), and the
tests compare both paths over whole trajectories.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .exceptions import ModelError
from .native import c_compiler  # (re-exported: the C compiler native code uses)
from .stages import StageData

if TYPE_CHECKING:
    from .models.base import Model
    from .problem import Condensed, HorizonQP

#: Largest ``(N nu)^2 (N + 1) nx`` (multiply-adds of the condensed Hessian) for which the condensed QP is
#: compiled; beyond it the expression graph gets large and :meth:`Condensed.build` in NumPy is used.
CONDENSED_LIMIT = 60_000


def supports_compilation(model: Model) -> bool:
    """True when ``model`` has a symbolic discrete step (:meth:`~ltvmpc.models.Model.step_symbolic`: the Euler
    step of ``f_symbolic``, or the model's own) and symbolic path rows. Raises :class:`ModelError` naming the
    model when one of them raises anything but the "not available" errors (``ModelError``,
    ``NotImplementedError``, ``TypeError``, ``AttributeError``)."""
    try:
        import casadi as ca
    except ImportError:  # pragma: no cover - casadi is a dependency
        return False
    try:
        x, u, d = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("d", max(model.nd, 1))
        model.step_symbolic(x, u, d, ca)  # (a custom numeric step without its symbolic form raises)
        model.constraints_symbolic(x, u, d, ca)
    except (ModelError, NotImplementedError, TypeError, AttributeError):
        return False
    except Exception as exc:  # (a bug in the model's symbolic code: named, not a bare error from deep inside)
        raise ModelError(f"{type(model).__name__}.step_symbolic or constraints_symbolic raised {type(exc).__name__}: "
                         f"{exc} when called with CasADi symbols; fix it, or use LTVMPC(evaluation='numpy') (the "
                         f"numeric step, linearised by finite differences)") from exc
    return True


class FiniteDifferenceWarning(UserWarning):
    """``evaluation="auto"`` fell back to finite-difference Jacobians (see :func:`warn_auto_evaluation`)."""


#: model classes already warned about by :func:`warn_auto_evaluation` (one warning per class and process)
_WARNED: set[type] = set()


def finite_difference_fallback(model: Model) -> str | None:
    """Why ``evaluation="auto"`` linearises ``model`` by finite differences, naming what to add; None when it
    does not (the model compiles, or its Jacobians are its own: an overridden ``linearize``,
    ``linearize_batch`` or ``linearize_all``, and ``constraint_jacobians`` for its path rows)."""
    from .models.base import Model, has_own_step
    from .models.linear import LinearModel
    if isinstance(model, LinearModel) or supports_compilation(model):
        return None
    cls = type(model)
    own_dynamics = any(getattr(cls, k) is not getattr(Model, k)
                       for k in ("linearize", "linearize_batch", "linearize_all"))
    own_rows = (not model.ng or cls.linearize_all is not Model.linearize_all
                or any(getattr(cls, k) is not getattr(Model, k)
                       for k in ("constraint_jacobians", "constraint_jacobians_batch")))
    if own_dynamics and own_rows:
        return None
    import casadi as ca
    x, u, d = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("d", max(model.nd, 1))
    missing = []
    try:
        model.step_symbolic(x, u, d, ca)
    except Exception:  # (whatever the model raises: the method is missing or does not work on symbols)
        missing.append("step_symbolic(x, u, d, ops) (the same discrete step as its step())" if has_own_step(model)
                       else "f_symbolic(x, u, d, ops)")
    try:
        model.constraints_symbolic(x, u, d, ca)
    except Exception:
        missing.append("constraints_symbolic(x, u, d, ops)")
    what = " and ".join(missing) if missing else "symbolic forms that casadi can differentiate"
    return (f"{cls.__name__} is linearised by central finite differences (evaluation='auto' found no symbolic "
            f"model to compile): give it {what}, or build it with Model.from_casadi, for exact Jacobians and the "
            f"compiled evaluation; pass evaluation='numpy' to keep finite differences without this warning")


def warn_auto_evaluation(model: Model, requested: str, resolved: str, stacklevel: int = 3) -> bool:
    """Warn (a :class:`FiniteDifferenceWarning`, once per model class) when ``evaluation=requested`` was
    ``"auto"`` and resolved to ``"numpy"`` with finite-difference Jacobians (:func:`finite_difference_fallback`).
    Returns whether it warned. ``stacklevel`` 3 points at the caller of the controller's constructor."""
    if requested != "auto" or resolved != "numpy" or type(model) in _WARNED:
        return False
    message = finite_difference_fallback(model)
    if message is None:
        return False
    import warnings
    _WARNED.add(type(model))
    warnings.warn(message, FiniteDifferenceWarning, stacklevel=stacklevel)
    return True


#: Largest written-out function (CasADi instructions) compiled with ``-O1``; larger ones get ``-O0``. gcc's
#: optimiser is superlinear on the one long function body CasADi generates for a graph with every stage
#: written out: for the UAM's sparse stage function at N = 100 (19.6k instructions) ``-O1`` took 24-27 s and
#: ``-O0`` 1.5-2.5 s, and at N = 400 (78k) ``-O1`` was stopped after 12 minutes and 11 GB of memory. The stage
#: function is therefore compiled as one stage's code mapped over the horizon (``-O3``, see
#: :meth:`CompiledStep._build_stages`); the limit still applies to the condensed QP's function.
JIT_O1_LIMIT = 6000


def jit_compile(fun: Any, flags: tuple[str, ...] | None = None) -> tuple[Any, Path]:
    """``fun`` as C code compiled to a shared library (cached by the hash of its code) and loaded back:
    ``(function, library path)``; the library exports the generated C entry point under ``fun.name()``.

    Needs a C compiler (``$CC``, split as a shell would, else ``gcc`` or ``cc``: :func:`~ltvmpc.native.c_compiler`);
    raises :class:`ConfigurationError` without one, saying why (e.g. a ``$CC`` naming no program).
    Without ``flags``, functions up to :data:`JIT_O1_LIMIT` instructions are compiled with ``-O1`` (about a
    second at N = 7), larger ones with ``-O0`` (a few seconds at N = 100, about 10 s at N = 400); a function
    whose body does not grow with the horizon (the mapped stage function) is given ``("-O3",)``. Later
    controllers with the same function (same model, horizon, weights and bounds) load the cached library.
    """
    import casadi as ca

    from .exceptions import ConfigurationError
    from .native import build_library, compiler_problem
    if not c_compiler():
        raise ConfigurationError(f"evaluation='jit' needs a C compiler: {compiler_problem()}; or use "
                                 f"evaluation='compiled' instead")
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{fun.name()}.c", {"with_header": False})
        gen.add(fun)
        gen.generate(tmp + os.sep)
        if flags is None:
            flags = ("-O1",) if fun.n_instructions() <= JIT_O1_LIMIT else ("-O0",)
        so = build_library(Path(tmp) / f"{fun.name()}.c", fun.name(), flags=flags)
    return ca.external(fun.name(), str(so)), so


class BufferedFunction:
    """A CasADi function of one input vector and one output vector, called through its buffer.

    The inputs are concatenated into one preallocated vector; the function writes into one preallocated
    result vector, and the outputs come back as views into a fresh copy of it (a new array per call, so a
    returned QP is never overwritten by the next step). Sizes are checked at construction and per call: the
    buffer writes raw memory.
    """

    def __init__(self, ca: Any, inputs: list, outputs: list, out_shapes: list[tuple[int, ...]], name: str,
                 jit: bool = False, flags: tuple[str, ...] | None = None) -> None:
        self.in_sizes = [int(i.numel()) for i in inputs]
        if isinstance(outputs[0], ca.MX):  # an MX graph (calls of mapped functions): one symbolic input vector
            arg = ca.MX.sym("arg", sum(self.in_sizes))
            parts = ca.vertsplit(arg, np.concatenate([[0], np.cumsum(self.in_sizes)]).astype(int).tolist())
            parts = [ca.reshape(p, i.shape) for p, i in zip(parts, inputs)]  # (column-major, as the SX inputs)
            outputs = ca.Function(f"{name}_parts", inputs, outputs)(*parts)
            sx_in = [arg]
        else:
            sx_in = [ca.vertcat(*inputs)]
        sx_out = [ca.vertcat(*[ca.reshape(ca.densify(o), -1, 1) for o in outputs])]
        self.fun = ca.Function(name, sx_in, sx_out)
        #: the CasADi function as built, before any compilation (``jit`` replaces :attr:`fun` by the loaded
        #: library's external function, which CasADi cannot generate as C again): for code generation, e.g. by
        #: :func:`ltvmpc.export.export_c`
        self.source = self.fun
        #: the compiled library (``jit``), which exports the function's C entry point under ``fun.name()``
        self.library: Path | None = None
        if jit:  # a name unique to this function, so that libraries of different controllers never clash
            digest = hashlib.sha256(self.fun.serialize().encode()).hexdigest()[:16]
            self.source = ca.Function(f"{name}_{digest}", sx_in, sx_out)
            self.fun, self.library = jit_compile(self.source, flags)
        sizes = [int(np.prod(s)) for s in out_shapes]
        if [int(o.numel()) for o in outputs] != sizes or self.fun.nnz_out(0) != sum(sizes):
            raise AssertionError("compiled step: output sizes do not match their declared shapes")
        self.out_shapes = out_shapes
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int).tolist()
        self.n_out = self.offsets[-1]
        self.arg = np.zeros(sum(self.in_sizes))
        self.res = np.zeros(self.n_out)
        self.buf, self.eval = self.fun.buffer()
        self.buf.set_arg(0, memoryview(self.arg))  # type: ignore[arg-type]  # (an ndarray is a buffer)
        self.buf.set_res(0, memoryview(self.res))  # type: ignore[arg-type]

    def arg_views(self, shapes: list[tuple[int, ...]]) -> list[np.ndarray]:
        """Views of the argument buffer, one per input in the given shapes (their sizes checked), to write the
        inputs in place and call :attr:`eval` without the concatenation of :meth:`evaluate`."""
        if [int(np.prod(s)) for s in shapes] != self.in_sizes:
            from .exceptions import ShapeError
            raise ShapeError(f"compiled step inputs have sizes {self.in_sizes}, not those of {shapes}")
        o = np.concatenate([[0], np.cumsum(self.in_sizes)]).astype(int)
        return [self.arg[o[i]:o[i + 1]].reshape(s) for i, s in enumerate(shapes)]

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        sizes = self.in_sizes
        for i, a in enumerate(args):
            if a.size != sizes[i]:
                from .exceptions import ShapeError
                raise ShapeError(f"compiled step input {i} has {a.size} values, expected {sizes[i]}")
        return self.views(self.flat(*args))

    def flat(self, *args: np.ndarray) -> np.ndarray:
        """Evaluate; the outputs concatenated in one new vector."""
        self.evaluate(*args)
        return self.res.copy()

    def evaluate(self, *args: np.ndarray) -> None:
        """Evaluate into the result buffer :attr:`res` (overwritten by the next call)."""
        np.concatenate([a.reshape(-1) for a in args], out=self.arg)
        self.eval()

    def views(self, out: np.ndarray) -> list:
        """The outputs as views of :meth:`flat`'s vector, in their declared shapes."""
        o = self.offsets
        return [out[o[i]:o[i + 1]] if len(s) == 1 else out[o[i]:o[i + 1]].reshape(s)
                for i, s in enumerate(self.out_shapes)]


class CompiledStep:
    """Compiled per-step data of a :class:`~ltvmpc.problem.HorizonQP` (and its :class:`Condensed` form).

    :meth:`stages` returns the step's :class:`~ltvmpc.stages.StageData` (what :func:`~ltvmpc.stages.linearize_stages`
    computes in NumPy); :meth:`condensed` returns the whole condensed QP, with the stage-0 path rows used for
    the hard check of the applied input. Inputs: ``x0 (nx,)`` measured state, ``Xbar (N+1, nx)``, ``Ubar (N,
    nu)`` trajectory, ``D (N, nd)`` disturbances (float64), and for :meth:`condensed` the state references
    ``Xref (N+1, nx)``.
    """

    def __init__(self, layout: HorizonQP, condensed: Condensed | None = None, jit: bool = False,
                 polygon_facets: int | None = None) -> None:
        import casadi as ca
        self.ca = ca
        self.jit = bool(jit)
        L = layout
        m = L.model
        self.layout = L
        nx, nu, nd, N, ng = L.nx, L.nu, m.nd, L.N, L.ng
        self.nd = max(nd, 1)  # a model without disturbances gets one unused (zero) input per stage
        x, u, d = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("d", self.nd)
        F = ca.vertcat(*m.step_symbolic(x, u, d, ca))  # the model's discrete step (default: Euler of f)
        g = ca.vertcat(*m.constraints_symbolic(x, u, d, ca)) if ng else ca.SX(0, 1)
        Ax, Bu = ca.jacobian(F, x), ca.jacobian(F, u)
        Gx, Gu = ca.jacobian(g, x), ca.jacobian(g, u)
        # the rows C x + D u <= d at (x, u, d): C, D, d = C xbar + D ubar - g; per stage with A, B, c
        row_exprs = [Gx, Gu, ca.mtimes(Gx, x) + ca.mtimes(Gu, u) - g]
        stage = ca.Function("stage", [x, u, d], [Ax, Bu, F - ca.mtimes(Ax, x) - ca.mtimes(Bu, u)] + row_exprs)
        rows = ca.Function("rows", [x, u, d], row_exprs)
        flat = lambda M: ca.reshape(M.T, -1, 1)  # row-major flattening of a matrix
        #: one stage's data (A, B, c, C, D, d), each flattened row-major, and the terminal rows likewise: the
        #: functions the jit stage function maps over the horizon
        self._stage_flat = ca.Function("stage_flat", [x, u, d], [flat(o) for o in stage(x, u, d)])
        self._rows_flat = ca.Function("rows_flat", [x, u, d], [flat(o) for o in rows(x, u, d)])
        x0 = ca.SX.sym("x0", nx)
        xs = [ca.SX.sym(f"x_{j}", nx) for j in range(N + 1)]
        us = [ca.SX.sym(f"u_{j}", nu) for j in range(N)]
        ds = [ca.SX.sym(f"d_{j}", self.nd) for j in range(N)]
        self._stages = [stage(xs[j], us[j], ds[j]) for j in range(N)]
        # path-row blocks (C, D, d): one per stage, and the terminal block on x_N with u_{N-1} held
        self._blocks = [s[3:] for s in self._stages]
        if L.terminal_rows:
            self._blocks.append(rows(xs[N], us[N - 1], ds[N - 1]))
        self._sym = (x0, xs, us, ds)
        self._xref = ca.SX.sym("xref", (N + 1) * nx)
        self.stage_fn = self._build_stages()
        self._condensed: BufferedFunction | None = None
        #: ``(facets, scale)`` when the condensed function also writes the terminal ellipse's inscribed
        #: polygon rows after ``G, h`` (QP-only backends: the QP's linear part is then not rebuilt per step)
        self.polygon: tuple[int, float] | None = None
        if condensed is not None and (N * nu) ** 2 * (N + 1) * nx <= CONDENSED_LIMIT:
            self._condensed = self._build_condensed(condensed, polygon_facets)
        self.condensed_compiled = self._condensed is not None
        self._check(condensed)

    @property
    def stage_function(self) -> Any:
        """The stage function as a CasADi ``Function`` of one input ``[x0 (nx) | X ((N+1) nx) | U (N nu) |
        D (N max(nd, 1))]`` and one output ``[A, B, c, C, D, d, Gu0, h0]`` (each flattened row-major; see
        :meth:`_build_stages`), as built before any compilation: with ``jit=True`` the mapped graph whose
        generated C is one stage's code in a loop. Read-only; for code generation (:mod:`ltvmpc.export`)."""
        return self.stage_fn.source

    # ------------------------------------------------------------------ graph construction
    def _inputs(self, with_refs: bool = False) -> list:
        ca = self.ca
        x0, xs, us, ds = self._sym
        ins = [x0, ca.vertcat(*xs), ca.vertcat(*us), ca.vertcat(*ds)]
        return ins + [self._xref] if with_refs else ins

    def _row0(self) -> list:
        """Stage 0's rows as ``Gu0 u <= h0`` at the measured state (``h0 = d_0 - C_0 x0``)."""
        C, D, d = self._blocks[0]
        return [D.T, d - self.ca.mtimes(C, self._sym[0])]  # D (ng, nu) as row-major

    def _build_stages(self) -> BufferedFunction:
        """The stage function: ``[x0, X, U, D]`` to ``[A, B, c, C, D, d, Gu0, h0]`` (each flattened row-major).

        Evaluated by CasADi's virtual machine it is one ``SX`` graph, every stage written out. Compiled
        (``jit``) it is an ``MX`` graph that maps the one-stage function :attr:`_stage_flat` over the horizon:
        the generated C code is a loop around one stage's code, whose size does not grow with ``N``, so it is
        compiled with ``-O3`` in a fraction of a second at any horizon (the written-out graph needs ``-O0``
        beyond :data:`JIT_O1_LIMIT` instructions). For the paper's model at N = 100 it evaluates in about 6 us,
        against about 34 us for the written-out graph in CasADi's virtual machine (``python
        examples/riccati_checks.py --jit``).
        """
        ca, L = self.ca, self.layout
        flat = lambda M: ca.reshape(M.T, -1, 1)  # row-major flattening of a matrix
        N, nx, nu, ng, nb = L.N, L.nx, L.nu, L.ng, L.n_blocks
        shapes = [(N, nx, nx), (N, nx, nu), (N, nx), (nb, ng, nx), (nb, ng, nu), (nb, ng), (ng, nu), (ng,)]
        self.flat_size = F = sum(int(np.prod(sh)) for sh in shapes[:6])
        self._rows0_slices = (slice(F, F + ng * nu), slice(F + ng * nu, F + ng * nu + ng), (ng, nu))
        if self.jit:
            return self._build_stages_mapped(shapes)
        outs = [ca.vertcat(*[flat(s[i]) for s in self._stages]) for i in range(3)]
        if ng:
            outs += [ca.vertcat(*[flat(b[i]) for b in self._blocks]) for i in range(3)]
        else:
            outs += [ca.SX(0, 1)] * 3
        # after the stage data: stage 0's rows at the measured state (Gu0 u <= h0), for the input check
        outs += self._row0() if ng else [ca.SX(0, 1)] * 2
        return BufferedFunction(ca, self._inputs(), outs, shapes, "ltvmpc_stage_step")

    def _build_stages_mapped(self, shapes: list[tuple[int, ...]]) -> BufferedFunction:
        """:meth:`_build_stages` for ``jit``: :attr:`_stage_flat` mapped over the stages (see there)."""
        ca, L = self.ca, self.layout
        N, nx, nu, ng, nd = L.N, L.nx, L.nu, L.ng, self.nd
        x0, X, U, D = ca.MX.sym("x0", nx), ca.MX.sym("X", nx, N + 1), ca.MX.sym("U", nu, N), ca.MX.sym("D", nd, N)
        # (column j of X is x_j: the argument vector holds the stages one after the other, as the SX inputs)
        A, B, c, C, Dm, d = self._stage_flat.map(N)(X[:, :N], U, D)  # each (entries of one stage, N)
        outs = [ca.vec(A), ca.vec(B), ca.vec(c)]  # column-major: stage after stage, as the SX graph's vertcat
        if ng:
            blocks = [[ca.vec(C)], [ca.vec(Dm)], [ca.vec(d)]]
            if L.terminal_rows:  # the terminal block on x_N with u_{N-1} held, as in __init__
                for part, t in zip(blocks, self._rows_flat(X[:, N], U[:, N - 1], D[:, N - 1])):
                    part.append(t)
            outs += [ca.vertcat(*b) for b in blocks]
            # stage 0's rows at the measured state: Gu0 = D_0 (row-major, as _row0's D.T column-major) and
            # h0 = d_0 - C_0 x0, with C_0 (ng, nx) from its row-major column of C
            outs += [Dm[:, 0], d[:, 0] - ca.mtimes(ca.reshape(C[:, 0], nx, ng).T, x0)]
        else:
            outs += [ca.MX(0, 1)] * 5
        return BufferedFunction(ca, [x0, X, U, D], outs, shapes, "ltvmpc_stage_step", jit=True, flags=("-O3",))

    def _build_condensed(self, C: Condensed, polygon_facets: int | None = None) -> BufferedFunction:
        ca, L = self.ca, self.layout
        x0, xs, us, _ = self._sym
        N, nx, nu, ng, nU, ny = L.N, L.nx, L.nu, L.ng, C.nU, C.ny
        # [Gamma_k | omega_k] by forward substitution, as Condensed.propagate
        Mk = ca.horzcat(ca.SX(nx, nU), x0)
        Ms = [Mk]
        for k, s in enumerate(self._stages):
            add = ca.SX(nx, nU + 1)
            add[:, k * nu:(k + 1) * nu] = s[1]
            add[:, nU] = s[2]
            Mk = ca.mtimes(s[0], Mk) + add
            Ms.append(Mk)
        Gam = [M[:, :nU] for M in Ms]
        om = [M[:, nU] for M in Ms]
        Gf, omf = ca.vertcat(*Gam), ca.vertcat(*om)
        W = ca.DM(C.W)
        WG = ca.mtimes(W, Gf)
        H = ca.SX(ca.DM(C.H_const))
        H[:nU, :nU] = H[:nU, :nU] + ca.mtimes(Gf.T, WG)
        q = ca.vertcat(ca.mtimes(WG.T, omf - self._xref), ca.DM(C.q_slack))
        G = ca.SX(L.m_in, ny)
        hp = []
        for j, (Cj, Dj, dj) in enumerate(self._blocks):  # as Condensed.build
            Gj = ca.mtimes(Cj, Gam[j])
            k = min(j, N - 1)
            Gj[:, k * nu:(k + 1) * nu] = Gj[:, k * nu:(k + 1) * nu] + Dj
            G[j * ng:(j + 1) * ng, :nU] = Gj
            hp.append(dj - ca.mtimes(Cj, om[j]))
        hs = []
        for r, (st, si, sg, bd) in enumerate(zip(C.sb_stage, C.sb_state, C.sb_sign, C.sb_bound)):
            G[L.m_path + r, :nU] = sg * Gam[st][si, :]
            hs.append(bd - sg * om[st][si])
        if C.G_rate.size:
            G[C.rate.start:C.rate.stop, :nU] = ca.DM(C.G_rate)
        G[:, nU:] = ca.DM(C.G_slack)
        h = ca.vertcat(*(hp + hs), ca.DM(C.h_rate))
        outs = [H, q, G.T, h]
        shapes = [(ny, ny), (ny,), (L.m_in, ny), (L.m_in,)]
        if L.i_w.size:
            Lt = ca.DM(L.L_terminal_t)
            Fc = ca.SX(nx, ny)
            Fc[:, :nU] = ca.mtimes(Lt, Gam[N])
            fc = ca.mtimes(Lt, om[N] - self._xref[N * nx:])
            if polygon_facets is not None:  # rows n_k'(F y + f) <= scale (e'y + d), as inner_polytope_rows
                from .qp import polytope_normals
                normals, scale = polytope_normals(nx, int(polygon_facets))
                self.polygon = (int(polygon_facets), scale)
                Nm, k = ca.DM(np.asarray(normals)), normals.shape[0]
                e = ca.DM(C.e).T
                G_poly = ca.mtimes(Nm, Fc) - scale * ca.repmat(e, k, 1)
                h_poly = scale * L.terminal_level - ca.mtimes(Nm, fc)  # (i_w exists with beta)
                outs[2:4] = [ca.vertcat(G, G_poly).T, ca.vertcat(h, h_poly)]
                shapes[2:4] = [(L.m_in + k, ny), (L.m_in + k,)]
            outs += [Fc.T, fc]
            shapes += [(nx, ny), (nx,)]
        outs += [Gf.T, omf] + self._row0()
        shapes += [((N + 1) * nx, nU), ((N + 1) * nx,), (ng, nu), (ng,)]
        return BufferedFunction(ca, self._inputs(with_refs=True), outs, shapes, "ltvmpc_condensed_step", self.jit)

    # ------------------------------------------------------------------ evaluation
    def stages(self, x0: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, D: np.ndarray) -> StageData:
        """The step's :class:`~ltvmpc.stages.StageData` along ``Xbar (N+1, nx)``, ``Ubar (N, nu)``."""
        fn = self.stage_fn
        # (the inputs' total size is checked by the concatenation into the function's argument buffer)
        out = fn.flat(x0, Xbar, Ubar, D)  # [A, B, c, C, D, d, Gu0, h0] in one vector
        F, (sGu, sh, shape) = self.flat_size, self._rows0_slices
        # the six stage arrays are views made on first use (the sparse QP reads the flat vector only)
        return StageData(x0, flat=out[:F], views=lambda _flat: fn.views(out)[:6],
                         rows0=(out[sGu].reshape(shape), out[sh]))

    def condensed(self, x0: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, D: np.ndarray,
                  Xref: np.ndarray) -> list[np.ndarray]:
        """``(H, q, G, h[, F, f], Gamma ((N+1) nx, N nu), omega ((N+1) nx,), Gu0 (ng, nu), h0 (ng,))`` of the
        condensed QP for state references ``Xref (N+1, nx)`` (``q`` without the inputs' linear cost; ``F, f``
        only with a terminal ellipse; with :attr:`polygon` the rows of ``G, h`` are followed by the
        ellipse's inscribed polygon rows)."""
        if self._condensed is None:
            raise ModelError("this compiled step was built without the condensed QP (formulation='sparse')")
        return self._condensed(x0, Xbar, Ubar, D, Xref)

    # ------------------------------------------------------------------ self-check
    def _check(self, condensed: Condensed | None) -> None:
        """Compare with the NumPy path at one random point; refuse a model whose numeric and symbolic
        forms disagree (the LTV controller would otherwise silently solve a different problem)."""
        from .models.checks import sample_box
        from .stages import References, linearize_stages
        L = self.layout
        m = L.model
        rng = np.random.default_rng(12345)
        # (inside the bounds, one-sided ones too: the middle half of each interval around the origin)
        X = sample_box(rng, m.x_lb, m.x_ub, np.zeros(m.nx), count=L.N + 1)
        U = sample_box(rng, m.u_lb, m.u_ub, np.zeros(m.nu), count=L.N)
        D = rng.uniform(0.0, 1.0, (L.N, self.nd))[:, :m.nd] if m.nd else np.zeros((L.N, 0))
        Dc = D if m.nd else np.zeros((L.N, 1))
        ref = linearize_stages(m, X[0], X, U, D, L.terminal_rows)
        got = self.stages(X[0], X, U, Dc)
        pairs = [(getattr(got, k), getattr(ref, k)) for k in ("A", "B", "c", "C", "D", "d")]
        if m.ng:  # the stage-0 rows of the input check
            assert got.rows0 is not None  # (the compiled function always returns them)
            pairs += list(zip(got.rows0, (ref.D[0], ref.d[0] - ref.C[0] @ X[0])))
        if self._condensed is not None and condensed is not None:
            Xr = 0.1 * rng.standard_normal((L.N + 1, L.nx))
            refs = References(Xr, np.zeros((L.N, L.nu)), np.zeros(L.nu))
            want, _ = condensed.build(ref, refs)
            out = self.condensed(X[0], X, U, Dc, Xr)
            if self.polygon is not None:
                G_ref, h_ref, _ = want.linear_part(self.polygon[0])
                pairs += list(zip(out[:4], [want.P, want.q, G_ref, h_ref]))
            else:
                pairs += list(zip(out[:4], [want.P, want.q, want.G, want.h]))
        for a, w in pairs:
            w = np.asarray(w, float)
            # loose enough for finite-difference Jacobians of a numeric model, far below a modelling error
            tol = 1e-6 * max(1.0, np.abs(w).max(initial=0.0))
            if a.shape != w.shape or not np.allclose(a, w, rtol=1e-5, atol=tol):
                raise ModelError(
                    f"{type(m).__name__}: the symbolic model (f_symbolic/constraints_symbolic, Euler step) and "
                    f"linearize_all disagree (largest difference {np.abs(a - w).max(initial=0.0):.3g}); fix the "
                    f"model or use LTVMPC(evaluation='numpy')")
