"""The step of a :class:`~ltvmpc.LinearModel` controller with the condensed formulation and DAQP, from maps
built once.

For a linear model the condensed QP's Hessian ``H`` and rows ``G`` (states eliminated, see
:class:`~ltvmpc.problem.Condensed`) never change; only its vectors do, and they are affine in this step's
data ``v = [x, D, x_ref, u_ref, u_prev]``: the linear cost ``f``, the rows' right-hand side ``h`` (the
terminal ellipse's inscribed polygon included), the variables' bounds, stage 0's path-row right-hand side
``h0`` and the sparse QP's ``z`` (states and inputs) given the condensed solution ``y``. At construction these
maps are derived from the controller's own Python pipeline (the stage data, :meth:`Condensed.build`,
:meth:`~ltvmpc.qp.ConicQP.linear_part`, :meth:`Condensed.expand`), evaluated at zero and at every unit vector
of the data they act on, and checked at a random point, so nothing here restates the formulation. A step is
then a few matrix-vector products, one ``daqp.Model.update`` and one ``solve`` (the workspace and its working
set kept from step to step, as :class:`~ltvmpc.solvers.daqp_backend.DAQPBackend` keeps them), the feasibility
check of :meth:`Backend.solve <ltvmpc.solvers.base.Backend.solve>` and the acceptance of ``u_0``.

It is an alternative to the riccati backend's native step (:mod:`ltvmpc.native_step`), with the same
interface, and is taken by :class:`~ltvmpc.LTVMPC` in the same way (``native_step``): whatever it does not
accept (a DAQP failure, a solution outside the backend's feasibility tolerance, a first input the
controller's check rejects) goes through the Python step, which stays the reference
(``tests/test_condensed_step.py``), and a solve over ``time_limit`` is a failed step there too. An
active-set solver on the condensed QP is the fastest tool for short horizons (``python -m solvers_bench
peers``); its per-step cost grows like ``(N nu)^2`` and its worst steps with the number of active-set
changes, so the sparse riccati path is the one for long horizons.
"""

from __future__ import annotations

import ctypes
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from .exceptions import ConfigurationError
from .native_step import references_in, sparse_affine_map, step_data_layout, write_references
from .solvers.base import ACCEPT_TOL, with_time_limit
from .stages import References

#: agreement (relative to the largest entry) of the derived maps with the Python pipeline at a random point
AFFINE_CHECK_TOL = 1e-9
#: DAQP's infinity (its bounds beyond this are treated as absent)
_INF = 1e30


def condensed_step_unavailable(ctrl: Any) -> str | None:
    """Why ``ctrl`` (an :class:`~ltvmpc.LTVMPC`) cannot take its steps from precomputed condensed maps, or
    None when it can."""
    from .solvers.daqp_backend import DAQPBackend
    if ctrl.evaluation != "constant":
        return f"evaluation={ctrl.evaluation!r} (the condensed step needs a LinearModel's constant stage data)"
    if type(ctrl.backend) is not DAQPBackend:
        return f"solver {ctrl.backend.name!r} is not 'daqp'"
    if ctrl.formulation != "condensed":
        return f"formulation={ctrl.formulation!r} (the step from condensed maps needs 'condensed')"
    if getattr(ctrl, "output_cost", None) is not None:
        return "an output cost (W: its Hessian is new at every step)"
    if ctrl.iterations != 1:
        return f"iterations={ctrl.iterations} (the condensed step solves one QP)"
    from .native import c_compiler
    from .solvers.riccati import installed_library_path
    if installed_library_path() is None and c_compiler() is None:
        return "no native library (this installation has none and there is no C compiler to build it)"
    return None


def _library() -> Any:
    """The native library's bound entry points (the generic build of ``pip install``, else the one compiled
    for riccati's smallest sizes); :class:`~ltvmpc.ConfigurationError` when neither exists."""
    from .solvers.riccati import installed_library_path
    from .solvers.riccati_lib import library as riccati_library
    return riccati_library(1, 1, specialize=installed_library_path() is None)


def _csr(M: Any) -> sp.csr_matrix:
    """``M`` as a CSR matrix with int64 indices, sorted in every row, and no stored zeros (the form the C
    products read)."""
    S = sp.csr_matrix(M, dtype=float)
    S.eliminate_zeros()
    S.sort_indices()
    S.indptr, S.indices = S.indptr.astype(np.int64), S.indices.astype(np.int64)
    return S


def _affine(f: Any, n_in: int, c: np.ndarray | None = None) -> tuple[np.ndarray, sp.csr_matrix]:
    """``(c, M)`` with ``f(e) = c + M e`` for the affine ``f`` of ``n_in`` inputs (``c = f(0)``, computed unless
    given), ``M (c.size, n_in)`` sparse, from :func:`~ltvmpc.native_step.sparse_affine_map`."""
    c = f(np.zeros(n_in)) if c is None else c
    if not np.isfinite(c).all():
        raise ConfigurationError("condensed step: a term of the QP's affine map is not finite")
    dst, src, coef = sparse_affine_map(f, c, n_in, "condensed step")
    return c, sp.csr_matrix((coef, (dst, src)), shape=(c.size, n_in))


class CondensedStep:
    """The maps, the DAQP workspace and the buffers of one controller's condensed step (built once).

    ``ctrl`` is an :class:`~ltvmpc.LTVMPC` for which :func:`condensed_step_unavailable` is None. Raises
    :class:`~ltvmpc.ConfigurationError` when the condensed QP's matrices depend on the step data or a derived
    map disagrees with the pipeline (guards on the derivation: neither happens for a LinearModel).

    Interface (shared with :class:`~ltvmpc.native_step.NativeStep`): :meth:`load`, :meth:`run`, :attr:`z`,
    :attr:`u`, :attr:`info` (``[0]`` DAQP's iterations, ``[7]`` the sparse QP's objective) and :attr:`times`
    (seconds outside and inside the solver).
    """

    constant = True

    def __init__(self, ctrl: Any) -> None:
        reason = condensed_step_unavailable(ctrl)
        if reason is not None:
            raise ConfigurationError(f"condensed step: {reason}")
        import daqp
        self._daqp = daqp
        self.ctrl = ctrl
        L, m, N, C = ctrl.qp, ctrl.model, ctrl.N, ctrl.condensed
        nx, nu, nd = m.nx, m.nu, m.nd
        self._facets = ctrl.backend.polygon_facets
        self._options = dict(ctrl.backend.options)
        self._tol = ctrl.backend.feasibility_tol
        #: ``{name: slice}`` of the step data ``[x, D, x_ref, u_ref, u_prev]`` (``v`` without its leading 1)
        self.layout = lay = step_data_layout(N, nx, nu, nd)
        self.n_v = lay["u_prev"].stop
        built0 = self._pipeline(np.zeros(self.n_v))
        qp0, basis0, _ = built0
        G0, _, _ = qp0.linear_part(self._facets)
        self._H = np.ascontiguousarray(np.asarray(qp0.P, float))
        self._G = np.ascontiguousarray(G0.toarray() if hasattr(G0, "toarray") else np.asarray(G0, float))
        self.n_y, self.m = self._H.shape[0], self._G.shape[0]
        self._hard = np.asarray(ctrl.hard_index, dtype=np.int64)
        n, ny, nh = L.n, self.n_y, self._hard.size
        # w = [y (n_y) | 1 | x | D | x_ref, u_ref, u_prev]: v = w[n_y:] is the step data with a leading 1, so that
        # every map is one product with a leading block of w (the references' block left out when they are zero)
        self._w = np.zeros(ny + 1 + self.n_v)
        self._w[ny] = 1.0
        self.v = self._w[ny:]
        self._data = self.v[1:]  # the step data, in the layout
        self._k0 = 1 + lay["D"].stop  # the leading entries of v without the references
        # the vectors [f (n_y) | ub (n_y) | h (m) | -lb (n_y) | h0 (nh) | h0 of every path row (ng, with hard
        # rows)] = Mv v: DAQP's upper bounds [ub; h] are one slice, [ub; h; -lb] the right-hand side of the
        # feasibility check, h0 that of stage 0's hard rows Gu0 u_0 <= h0 (all rows for the controller's
        # projection onto them)
        self._ng = m.ng if nh else 0
        self._o = np.cumsum([0, ny, ny, self.m, ny, nh, self._ng])
        # one pass of the pipeline per entry of v gives the vectors, z at y = 0 (Condensed.expand: the states
        # from the step data) and the sparse QP's linear cost q
        nvec = int(self._o[-1])
        c, M = _affine(self._probe, self.n_v, self._probe(np.zeros(self.n_v), built0))
        # (every map is kept sparse: most rows do not depend on the references, nor the states on them)
        col = lambda a: sp.csr_matrix(a.reshape(-1, 1))
        self._Mv = _csr(sp.hstack([col(c[:nvec]), M[:nvec]]))
        # the feasibility check of Backend.solve, [I; G; -I] y <= [ub; h; -lb], in one product
        self._IGI = _csr(np.vstack([np.eye(ny), self._G, -np.eye(ny)]))
        # z = Z w, followed by the rows [u_0; -u_0; Gu0 u_0] of the acceptance, compared with [hi; -lo; h0]
        refs0 = self._refs(np.zeros(self.n_v))
        _, Zy = _affine(lambda y: C.expand(y, basis0, refs0), ny)
        Z = sp.hstack([Zy, col(c[nvec:nvec + n]), M[nvec:nvec + n]], format="csr")
        Zu = Z[np.asarray(L.iu[0], dtype=np.int64)]
        self._Gu0 = np.zeros((0, nu))  # every path row's input matrix at stage 0 (constant), with hard rows
        if nh:  # (hard rows are path rows: ng > 0)
            rows = L.stage0_rows(ctrl.stage_data(np.zeros(nx), None, None, np.zeros((N, nd))), np.zeros(nx))
            self._Gu0 = np.asarray(rows[0], float)
        self._Z = _csr(sp.vstack([Z, Zu, -Zu, sp.csr_matrix(self._Gu0[self._hard]) @ Zu]))
        self._acc = np.zeros(2 * nu + nh)  # [hi; -lo; h0]
        # the sparse QP's objective 1/2 z'Pz + q'z, with its linear cost q = Mq v
        self._P = _csr(L.P)
        self._Mq = _csr(sp.hstack([col(c[nvec + n:]), M[nvec + n:]]))
        self._n, self._nu = n, nu
        self._refs_zero = True
        # the buffers the C products read and write (ltvmpc_condensed_pre / _post), and the views DAQP reads
        self._vec = np.zeros(self._Mv.shape[0])
        self._f, self._bu = self._vec[:ny], self._vec[ny:self._o[3]]
        self._bl = np.empty(ny + self.m)
        self._bl[ny:] = -_INF
        self._za = np.zeros(self._Z.shape[0])
        self.z = self._za[:n]
        self._lo, self._hi = np.zeros(nu), np.zeros(nu)
        self._u = np.zeros(nu)
        self.info = np.zeros(8)
        self.times = np.zeros(2)
        self._set_box(ctrl.input_box(L.zero_references.u_prev))
        self._dims = np.array([ny, self.m, nh, nu, n, self._k0, self._Mv.shape[0], self._o[3], self._Z.shape[0],
                               self._IGI.shape[0]], dtype=np.int64)
        parts = lambda S: [S.indptr, S.indices, S.data]
        self._keep = (parts(self._Mv) + [self.v, self._vec, self._bl] + parts(self._IGI) + parts(self._Z)
                      + parts(self._P) + parts(self._Mq)
                      + [self._w, self._acc, self._lo, self._hi, self._u, self.info, self._za])
        self._ptrs = np.array([a.ctypes.data for a in self._keep], dtype=np.uint64)
        pre, post = _library().condensed
        a = (ctypes.c_void_p(self._dims.ctypes.data), ctypes.c_void_p(self._ptrs.ctypes.data))
        self._pre = lambda: pre(*a)
        tol = (ctypes.c_double(self._tol), ctypes.c_double(ACCEPT_TOL))
        self._post = lambda: post(*a, *tol)
        self._model: Any = None
        self._check()

    # ------------------------------------------------------------------ the reference pipeline
    def _refs(self, v: np.ndarray) -> References:
        """The references in the step data ``v`` (without the leading 1)."""
        m = self.ctrl.model
        return references_in(v, self.layout, self.ctrl.N, m.nx, m.nu)

    def _pipeline(self, v: np.ndarray) -> tuple[Any, Any, Any]:
        """The controller's condensed QP, its basis and the stage data for the step data ``v`` (without the
        leading 1)."""
        ctrl, lay = self.ctrl, self.layout
        x, D = v[lay["x"]], v[lay["D"]].reshape(ctrl.N, ctrl.model.nd)
        data = ctrl.stage_data(x, None, None, D)
        qp, basis = ctrl.condensed.build(data, self._refs(v))
        return qp, basis, data

    def _vectors(self, v: np.ndarray, built: tuple | None = None) -> np.ndarray:
        """``[f, ub, h, -lb, h0 (hard rows), h0 (all rows)]`` of the pipeline at ``v`` (bounds clipped to DAQP's
        infinity; ``h0`` the right-hand side of stage 0's path rows, only with hard rows); ``built`` the
        pipeline's output at ``v`` if already computed."""
        qp, _, data = self._pipeline(v) if built is None else built
        _, h, _ = qp.linear_part(self._facets)
        h0 = self.ctrl.qp.stage0_rows(data, v[self.layout["x"]])[1] if self._hard.size else np.zeros(0)
        return np.concatenate([qp.q, np.minimum(qp.ub, _INF), h, -np.maximum(qp.lb, -_INF), h0[self._hard]
                               if self._hard.size else h0, h0])

    def _probe(self, v: np.ndarray, built: tuple | None = None) -> np.ndarray:
        """``[_vectors(v), z at y = 0, q]`` from one pass of the pipeline at ``v`` (``built`` its output if
        already computed)."""
        built = self._pipeline(v) if built is None else built
        refs = self._refs(v)
        z = self.ctrl.condensed.expand(np.zeros(self.n_y), built[1], refs)
        return np.concatenate([self._vectors(v, built), z, self.ctrl.qp.cost_vector(refs)])

    def _check(self) -> None:
        """The condensed matrices at a random point equal those at zero, and the maps give the pipeline's
        vectors, ``z`` and objective there."""
        ctrl, L = self.ctrl, self.ctrl.qp
        rng = np.random.default_rng(0)
        v = 0.1 * rng.standard_normal(self.n_v)
        built = self._pipeline(v)
        qp, basis, _ = built
        G, _, _ = qp.linear_part(self._facets)
        G = G.toarray() if hasattr(G, "toarray") else np.asarray(G)
        if not (np.allclose(qp.P, self._H, rtol=AFFINE_CHECK_TOL, atol=0.0)
                and np.allclose(G, self._G, rtol=AFFINE_CHECK_TOL, atol=AFFINE_CHECK_TOL)):
            raise ConfigurationError("condensed step: the condensed QP's matrices depend on the step data")
        y = rng.standard_normal(self.n_y)
        refs = self._refs(v)
        z = ctrl.condensed.expand(y, basis, refs)
        want = np.concatenate([self._vectors(v, built), z, [L.objective(z, refs)]])
        w = np.concatenate([y, [1.0], v])
        zm, qm = (self._Z @ w)[:self._n], self._Mq @ w[self.n_y:]
        got = np.concatenate([self._Mv @ w[self.n_y:], zm, [0.5 * zm @ (self._P @ zm) + qm @ zm]])
        scale = 1.0 + np.abs(want[np.abs(want) < _INF]).max()
        if not np.allclose(got, want, rtol=AFFINE_CHECK_TOL, atol=AFFINE_CHECK_TOL * scale):
            bad = int(np.argmax(np.abs(got - want)))
            raise ConfigurationError(f"condensed step: the derived maps disagree with the pipeline (entry {bad})")

    # ------------------------------------------------------------------ per step
    def reset(self) -> None:
        """Drop the DAQP workspace and its working set (the next step starts cold, as after construction)."""
        self._model = None

    def _set_box(self, box: tuple[np.ndarray, np.ndarray]) -> None:
        """The input box ``(lo, hi)`` of the acceptance, and its rows' right-hand side ``[hi; -lo]``."""
        nu = self._nu
        self._lo[:], self._hi[:] = box
        self._acc[:nu], self._acc[nu:2 * nu] = box[1], -box[0]

    def load(self, x: np.ndarray, D: np.ndarray, refs: References, box: tuple[np.ndarray, np.ndarray]) -> None:
        """Write one step's validated data: ``x (nx,)``, ``D (N, nd)``, ``refs`` and the input box
        ``(lo, hi)``."""
        data, lay = self._data, self.layout
        data[lay["x"]] = x
        if D.size:
            data[lay["D"]] = D.ravel()
        zero = refs is self.ctrl.qp.zero_references
        if not zero:
            write_references(data, lay, refs)
        if zero != self._refs_zero:
            self._refs_zero = zero
            self._dims[5] = self._k0 if zero else self.v.size
        if self.ctrl.du_max is not None:
            self._set_box(box)

    #: the condensed step's data are constant: nothing to shift or linearise
    shifts = False

    def plan_parts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, int]:
        """``(u (nu,), X (N+1, nx), U (N, nu), largest slack, QP objective, solver iterations)`` of the plan
        after :meth:`run` returned 0."""
        X, U, S = self.ctrl.qp.unpack(self.z)
        return (self._u.copy(), X, U, float(S.max()) if S.size else 0.0, float(self.info[7]),
                int(self.info[0]))

    def accepted(self, plan: Any) -> None:
        """Nothing to keep of an accepted plan (the next step does not shift it)."""

    def run(self) -> int:
        """Solve the loaded step: 0 solved and accepted (:attr:`z` the sparse QP's solution, the applied input
        in :attr:`u`), 1 solved but the controller's check rejects the first input, 2 not solved (DAQP's setup
        or solve failed or raised, or its solution violates the rows by more than the backend's feasibility
        tolerance; after any of those the workspace is set up afresh at the next step). DAQP runs with the
        backend's settings and its time budget, as in the backend."""
        t0 = time.perf_counter()
        self._pre()
        t1 = time.perf_counter()
        y, flag, iterations = self._solve()
        t2 = time.perf_counter()
        self.info[0] = iterations
        if flag < 1:
            self._model = None  # (as the backend does after a failure)
            out = 2
        else:
            self._w[:self.n_y] = y
            out = int(self._post())
            if out == 1:  # the controller's own check: the box within its scaled tolerance, the hard rows
                out = self._projected()
            elif out == 2:  # (a solution outside the feasibility tolerance: the working set is not kept)
                self._model = None
        self.times[0] = (t1 - t0) + (time.perf_counter() - t2)
        self.times[1] = t2 - t1
        return out

    def _solve(self) -> tuple[Any, int, int]:
        """``(y, exitflag, iterations)`` of DAQP on the loaded vectors: the kept workspace updated, or a new one
        set up (after construction, a reset or a failure). A failed setup (exitflag < 0: DAQP's presolve found a
        row no point meets, or a bound beyond its infinity; the workspace is then unusable) or an exception
        inside DAQP is a failed solve (exitflag 0 or the setup's), and no workspace is kept."""
        try:
            if self._model is None:
                model = self._daqp.Model()
                setup = model.setup(self._H, self._f, self._G, self._bu, self._bl)
                flag = int(setup[0] if isinstance(setup, tuple) else setup)
                if flag < 0:
                    return None, flag, 0
                opts = with_time_limit(self._options, "time_limit", self.ctrl.backend.time_budget)
                if opts:  # (the settings property returns a copy: assign the whole dict)
                    model.settings = {**model.settings, **opts}
                self._model = model
            else:
                self._model.update(f=self._f, bupper=self._bu, blower=self._bl)
            y, _, flag, info = self._model.solve()
        except Exception:  # (a DAQP error is a failed solve: the Python step decides, as after any failure)
            self._model = None
            return None, 0, 0
        return y, int(flag), int(info["iterations"])

    def _projected(self) -> int:
        """The controller's check of ``u_0`` (``checked_input``) where the product's check did not pass it at
        once: an input within the scaled tolerance of the box and of stage 0's hard rows is projected onto them
        (a row an active-set solution holds with equality is often 1e-15 above it); 0 with that input, else 1
        (the Python step then decides)."""
        n, nu, o = self._n, self._nu, self._o
        rows = (self._Gu0, self._vec[o[5]:o[6]]) if self._ng else None
        u = self.ctrl.checked_input(self._data[self.layout["x"]], self._za[n:n + nu].copy(), None,
                                     (self._lo, self._hi), rows)
        if u is None:
            return 1
        self._u[:] = u  # (in place: the C product writes u there)
        return 0

    @property
    def u(self) -> np.ndarray:
        """The accepted first input (a copy), after :meth:`run` returned 0."""
        return self._u.copy()
