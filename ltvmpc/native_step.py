"""The whole controller step in one native call, for the ``riccati`` backend.

A step of :class:`~ltvmpc.LTVMPC` builds the horizon QP from this step's stage data (the model linearised
along the shifted plan), solves it and checks the first input. With ``solver="riccati"``, ``iterations=1``
and stage data that come either from a :class:`~ltvmpc.LinearModel` (built once) or from the compiled stage
function (``evaluation="compiled"`` or ``"jit"``), all of that is one C call, ``ltvmpc_native_step`` in
``solvers/riccati_ipm.c`` (with ``"compiled"``, CasADi's virtual machine evaluates the stage function just
before it):

* with ``evaluation="jit"``, the previous plan shifted one stage (as ``LTVMPC.trajectory``) into the stage
  function's argument vector and the function's generated C entry point on it;
* the QP's stage-value vector ``ext = [flat stage data | x0 | constants]``
  (:meth:`~ltvmpc.problem.HorizonQP.assemble`): the flat data copied from the compiled function's result,
  or for a LinearModel kept as built, with its disturbance terms ``E_k d_k``, ``-F d_k`` applied as an affine
  map of the forecast;
* ``b`` and ``h`` gathered from ``ext`` with the assembly's own index (``HorizonQP.bh_src``), and the
  references' terms on ``b``, ``q``, ``h`` as an affine map of ``x_ref``, ``u_ref``, ``u_prev``;
* the solve from the default start, and the acceptance of ``u_0`` (the input box within the shared
  tolerance, stage 0's hard rows at the measured state);
* the accepted plan's states and inputs (``HorizonQP.unpack``), kept for the next step's shift, and its
  largest slack.

Python's part of a step is one call too, where it can be: ``StepCall`` (the CPython extension
``ltvmpc/_stepcall.c``) takes ``(t0, x, d)``, or ``(t0, x, d, x_ref, u_ref, u_prev)`` for a step with
references (``t0`` the step's start on ``time.perf_counter``'s clock; no term of a riccati QP reads
``u_prev``, but it is checked as in the Python step), checks that they are finite float64 arrays of the
shapes :meth:`~ltvmpc.LTVMPC.step` accepts, writes them into the call's buffers, makes the native call
and returns the accepted step's :class:`~ltvmpc.controller.Plan` (copies of the plan's arrays, its numbers
and times, with the other attributes of :func:`plan_template`), instead of NumPy slicing, a ``ctypes``
call, three array copies and the dataclass's ``__init__`` in Python; a step whose solve took longer than
the controller's ``time_limit`` comes back as its parts, for the fallback.
That is where a step spends the most time when it starts with cold caches, as a control loop's step does
after the loop ran other work (``tools/host_probe.py``, its ``cold`` probe). Anything else (a list,
another dtype, a non-finite entry) goes through :meth:`NativeStep.load` and
:meth:`NativeStep.run`, with the same native call.

The affine maps are derived from the Python assembly itself (evaluated at zero and at every unit vector of
the data they act on) and checked at a random point at construction, so the C code never restates the
problem's formulation; the shift and the stage function's result are checked there too. Without
``StepCall`` (a compiled model, or arguments of another form), Python validates the arguments, writes them
into the call's buffers and builds the :class:`~ltvmpc.controller.Plan`; on both paths it writes the
previous plan in when that came from elsewhere (the Python step or a fallback). The Python step stays the
reference: whatever the native call does not accept outright (no convergence from the default start, an
input to project onto the hard rows, a time limit exceeded) is handed to it, so the plan is the reference
path's in every case (``tests/test_native_step.py``).
"""

from __future__ import annotations

import ctypes
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from .arena import Arena
from .exceptions import ConfigurationError
from .stages import References

#: agreement (relative to the largest entry) of the derived maps with the assembly at a random point,
#: checked at construction
AFFINE_CHECK_TOL = 1e-9
#: the evaluations whose stage data the native step takes
EVALUATIONS = ("constant", "compiled", "jit")
#: sdims entry: 1 when NativeStep.X, U hold the previous plan
_HAS_PLAN = 24
_NOTHING_SEEN = object()


class CEntry:
    """The generated C entry point of a jit-compiled :class:`~ltvmpc.compiled.BufferedFunction` function, with the
    pointer and work arrays a C caller passes it (``int f(const double **arg, double **res, long long *iw,
    double *w, int mem)``, CasADi's code-generation interface; its sizes from the library's ``_work``
    function). The argument and result pointers are those of the function's own buffers ``fn.arg``, ``fn.res``.
    Raises :class:`~ltvmpc.ConfigurationError` when the library does not export it as expected."""

    def __init__(self, fn: Any, arena: Arena) -> None:
        if fn.library is None:
            raise ConfigurationError("native step: the stage function has no compiled library")
        name = fn.fun.name()
        self.lib = ctypes.CDLL(str(fn.library))  # (the library CasADi loaded: the same handle)
        try:
            entry, work = getattr(self.lib, name), getattr(self.lib, f"{name}_work")
            int_size = getattr(self.lib, f"{name}_casadi_int_size")
        except AttributeError as exc:
            raise ConfigurationError(f"native step: {fn.library} does not export {name}'s entry points") from exc
        int_size.restype = ctypes.c_int
        if int_size() != 8:
            raise ConfigurationError(f"native step: {name} uses a {int_size()}-byte casadi_int, not 8 bytes")
        sz = [ctypes.c_longlong() for _ in range(4)]
        work.restype = ctypes.c_int
        if work(*[ctypes.byref(s) for s in sz]) != 0 or fn.fun.n_in() != 1 or fn.fun.n_out() != 1:
            raise ConfigurationError(f"native step: {name} is not a function of one input and one output")
        n_arg, n_res, n_iw, n_w = (max(int(s.value), 1) for s in sz)
        self.address = int(ctypes.cast(entry, ctypes.c_void_p).value or 0)
        #: pointer arrays (first entry: the function's buffer; the rest scratch for the generated code), in
        #: ``arena`` with the rest of the native call's arrays
        self.argp = arena.zeros(n_arg, np.uint64)
        self.resp = arena.zeros(n_res, np.uint64)
        self.argp[0], self.resp[0] = fn.arg.ctypes.data, fn.res.ctypes.data
        self.iw = arena.zeros(n_iw, np.int64)
        self.w = arena.zeros(n_w)


def native_step_unavailable(ctrl: Any) -> str | None:
    """Why ``ctrl`` (an :class:`~ltvmpc.LTVMPC`) cannot take its steps in one native call, or None when it can."""
    from .solvers.riccati import RiccatiBackend
    if ctrl.evaluation not in EVALUATIONS:
        return (f"evaluation={ctrl.evaluation!r} (the native step takes a LinearModel's stage data or the compiled "
                f"stage function's: 'constant', 'compiled' or 'jit')")
    if type(ctrl.backend) is not RiccatiBackend:
        return f"solver {ctrl.backend.name!r} is not 'riccati'"
    if getattr(ctrl, "output_cost", None) is not None:
        return "an output cost (W: its Hessian is new at every step)"
    if ctrl.iterations != 1:
        return f"iterations={ctrl.iterations} (the native step solves one QP)"
    if ctrl.formulation != "sparse":
        return f"formulation={ctrl.formulation!r} (riccati's is 'sparse')"
    try:
        from . import _stepcall  # noqa: F401  (built by pip install, as the riccati library)
    except ImportError:
        return "the extension ltvmpc._stepcall is not built (pip install -e . builds it)"
    return None


def sparse_affine_map(f: Any, base: np.ndarray, n: int,
                      what: str = "native step") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The affine map ``f(e) = base + S e`` of ``n`` inputs as its nonzero terms ``(dst, src, coef)`` (int64,
    int64, float; sorted by ``dst``, then ``src``), from ``f`` at every unit vector; entries within rounding of
    ``base`` count as zero. Column by column, so memory grows with the terms, not with ``base.size * n``.
    ``what`` names the caller in the error a non-finite term raises."""
    dst, src, coef = [], [], []
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1.0
        col = f(e) - base
        col[np.abs(col) <= 1e-15 * (1.0 + np.abs(base))] = 0.0
        if not np.isfinite(col).all():
            raise ConfigurationError(f"{what}: a term of the QP's affine map is not finite")
        nz = np.flatnonzero(col)
        dst.append(nz)
        src.append(np.full(nz.size, i))
        coef.append(col[nz])
    if not dst:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    d, s, c = np.concatenate(dst), np.concatenate(src), np.concatenate(coef)
    order = np.lexsort((s, d))
    return d[order].astype(np.int64), s[order].astype(np.int64), c[order]


def step_data_layout(N: int, nx: int, nu: int, nd: int) -> dict[str, slice]:
    """``{name: slice}`` of a fast step's data vector ``[x, D, x_ref, u_ref, u_prev]`` (``x (nx,)``, the
    forecast ``D (N, nd)``, ``x_ref (N+1, nx)``, ``u_ref (N, nu)``, ``u_prev (nu,)``, each flattened)."""
    out, o = {}, 0
    for name, size in (("x", nx), ("D", N * nd), ("x_ref", (N + 1) * nx), ("u_ref", N * nu), ("u_prev", nu)):
        out[name] = slice(o, o + size)
        o += size
    return out


def references_in(v: np.ndarray, lay: dict[str, slice], N: int, nx: int, nu: int) -> References:
    """The :class:`~ltvmpc.stages.References` held in the step data ``v`` (layout ``lay``), as copies."""
    X, U = v[lay["x_ref"]].reshape(N + 1, nx), v[lay["u_ref"]].reshape(N, nu)
    return References(X.copy(), U.copy(), v[lay["u_prev"]].copy(), not (X.any() or U.any()))


def write_references(v: np.ndarray, lay: dict[str, slice], refs: References) -> None:
    """Write ``refs`` into the step data ``v`` (layout ``lay``): the inverse of :func:`references_in`."""
    v[lay["x_ref"]] = refs.x.ravel()
    v[lay["u_ref"]] = refs.u.ravel()
    v[lay["u_prev"]] = refs.u_prev


def plan_template(context: Any = None) -> dict[str, Any]:
    """The attributes of an accepted native step's :class:`~ltvmpc.controller.Plan`, in the class's field order:
    status ``"optimal"``, the controller's ``context`` (its :class:`~ltvmpc.diagnostics.PlanContext`), every
    other field's default, None for those ``StepCall`` writes at every step (``u``, ``X``, ``U``, and the
    fields made by a factory: ``times``, ``iteration_status``)."""
    from dataclasses import MISSING, fields

    from .controller import Plan
    fixed = {"status": "optimal", "context": context}
    return {f.name: fixed[f.name] if f.name in fixed else None if f.default is MISSING else f.default
            for f in fields(Plan)}


class NativeStep:
    """The maps and buffers of one controller's native step (built once, at construction).

    ``ctrl`` is an :class:`~ltvmpc.LTVMPC` for which :func:`native_step_unavailable` is None. Raises
    :class:`~ltvmpc.ConfigurationError` when the solver's stage map has no C gather for this structure or a
    derived map disagrees with the assembly (a guard on the derivation: neither happens for the layouts the
    controller builds).
    """

    def __init__(self, ctrl: Any) -> None:
        reason = native_step_unavailable(ctrl)
        if reason is not None:
            raise ConfigurationError(f"native step: {reason}")
        self.ctrl = ctrl
        L, m, N = ctrl.qp, ctrl.model, ctrl.N
        nx, nu, nd = m.nx, m.nu, m.nd
        self.constant = ctrl.evaluation == "constant"
        #: ``{name: slice}`` of the step data vector ``v``
        self.layout = step_data_layout(N, nx, nu, nd)
        self.n_v = self.layout["u_prev"].stop
        sm = ctrl.backend.stage_map(L.assemble(L.zero_stage_data()))
        if sm.fill is None:
            raise ConfigurationError("native step: the riccati stage map has no C gather for this structure")
        self._sm = sm
        F = L.flat_size
        n_ext = F + nx + L.consts.size
        m_b, m_h = L.m_eq, L.m_in
        o_b, o_q, o_h = n_ext, n_ext + m_b, n_ext + m_b + L.n
        ar = sm.arena  # (the stage map's: the call's whole working set side by side)
        self._T = ar.zeros(o_h + m_h)
        ext = self._T[:n_ext]
        ext[F + nx:] = L.consts
        terms1: tuple = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        reset1 = (np.zeros(0, np.int64), np.zeros(0))
        self._fn = None
        self._entry: CEntry | None = None
        if self.constant:  # the flat stage data: built once, plus the forecast's terms
            flat = lambda e: ctrl.stage_data(np.zeros(nx), None, None, e.reshape(N, nd)).flat_values()
            flat0 = flat(np.zeros(N * nd))
            dst, src, coef = sparse_affine_map(flat, flat0, N * nd)
            ext[:F] = flat0
            reset1 = (np.unique(dst), flat0[np.unique(dst)])
            terms1 = (dst, src + self.layout["D"].start, coef)
            self._res = ar.zeros(1)
        else:  # the compiled stage function writes [flat | Gu0 | h0] into its result buffer
            self._fn = ctrl.compiled.stage_fn
            self._res = self._fn.res
            #: its argument buffer as (x, Xbar, Ubar, D) views, written in place by linearize
            self._args_in = self._fn.arg_views([(nx,), (N + 1, nx), (N, nu), (N, max(nd, 1))])
            if ctrl.evaluation == "jit":  # the call itself shifts the plan and evaluates the stage function
                self._entry = CEntry(self._fn, ar)
        # the references' terms on b, q, h: differences of the assembly at fixed stage data (zeros: the terms do
        # not depend on them, and a model's Jacobians may not exist at the origin, e.g. a distance's)
        data = L.zero_stage_data()
        r0 = self.layout["x_ref"].start
        refs_part = lambda e: self._vectors(data, np.concatenate([np.zeros(r0), e]))
        dst, src, coef = sparse_affine_map(refs_part, refs_part(np.zeros(self.n_v - r0)), self.n_v - r0)
        # ([b | q | h] follows ext in T: an index of that vector is T's minus n_ext)
        q_const = L.cost_vector(L.zero_references)
        q_dst = np.unique(dst[(dst >= m_b) & (dst < m_b + L.n)])
        reset2 = (q_dst + n_ext, q_const[q_dst - m_b])
        terms2 = (dst + n_ext, src + r0, coef)
        self._T[o_q:o_q + L.n] = q_const
        self._reset_dst = ar.array(np.concatenate([reset1[0], reset2[0]]), np.int64)
        self._reset_val = ar.array(np.concatenate([reset1[1], reset2[1]]), np.float64)
        self._dst = ar.array(np.concatenate([terms1[0], terms2[0]]), np.int64)
        self._src = ar.array(np.concatenate([terms1[1], terms2[1]]), np.int64)
        self._coef = ar.array(np.concatenate([terms1[2], terms2[2]]), np.float64)
        # (copies: the C code holds their addresses, and nothing else may change them)
        self._b_src = ar.array(L.bh_src[:m_b], np.int64)
        self._h_src = ar.array(L.bh_src[m_b:], np.int64)
        self._hard = ar.array(ctrl.hard_index, np.int64)
        self.v = ar.zeros(self.n_v)
        self._box = ar.empty((2, nu))
        self._box[0], self._box[1] = ctrl.input_box(L.zero_references.u_prev)
        self._iu0 = ar.array(L.iu[0], np.int64)
        self.z = ar.zeros(L.n)
        self._u = ar.zeros(nu)
        self._info = sm.info
        self.times = ar.zeros(2)
        #: the plan's states and inputs (written by an accepted call; by :meth:`follow` for any other plan)
        self.X, self.U = ar.zeros((N + 1, nx)), ar.zeros((N, nu))
        #: ``[largest slack]`` of the accepted plan, in row units
        self.stats = ar.zeros(1)
        #: the plan :attr:`X`, :attr:`U` hold (:meth:`follow` writes another one in; the controller sets it to
        #: the plan its one call returned, which the call wrote there)
        self.seen: Any = _NOTHING_SEEN
        #: warm's copies of the plan to shift, x and the forecast (outside the arena: no step reads them)
        self._warm = (np.empty_like(self.X), np.empty_like(self.U), np.empty(nx),
                      np.empty((N, nd)) if nd else None)
        self._ix, self._iu = (ar.array(np.ravel(a), np.int64) for a in (L.ix, L.iu))
        self._is = ar.array(np.arange(L.slacks.start, L.slacks.stop), np.int64)
        self._slack_scales = ar.array(L.slack_scales, np.float64)
        ng, nb = L.ng, L.n_blocks
        oC = N * nx * nx + N * nx * nu + N * nx  # stage 0's C, D, d in the flat data [A, B, c, C, D, d]
        oD, od = oC + nb * ng * nx, oC + nb * ng * nx + nb * ng * nu
        self._sdims = ar.array([self.n_v, F, nx, nu, L.n, ng, o_b, o_q, o_h, reset1[0].size, terms1[0].size,
                                reset2[0].size, terms2[0].size, m_b, m_h, self._hard.size, oC, oD, od,
                                0 if self.constant else 1, 0 if self._entry is None else 1, N, nd, max(nd, 1),
                                0, self.layout["D"].start, self.layout["u_ref"].start, self._is.size],
                               np.int64)
        e = self._entry
        # (without an entry point the call never reads its arrays: placeholders)
        ew = (e.argp, e.resp, e.iw, e.w, self._fn.arg) if e is not None and self._fn is not None else (ar.zeros(1),) * 5
        self._keep = [self._reset_dst, self._dst, self._src, self._b_src, self._h_src, self._hard, self._iu0,
                      self._reset_val, self._coef, self._T, self._res, self._box[0], self._box[1], self.z, self._u,
                      *ew, self.X, self.U, self._ix, self._iu, self._is, self._slack_scales, self.stats]
        addr = [a.ctypes.data for a in self._keep]
        self._sp = ar.array(addr[:15] + [0 if e is None else e.address] + addr[15:], np.uint64)
        _, dims, ptrs, info = sm.ext_call
        self._call = sm.lib.native_step
        self._addresses = ar.array([self._sdims.ctypes.data, self._sp.ctypes.data, self.v.ctypes.data, dims.value,
                                    ptrs.value, ctrl.backend.start_addresses[0].value, info.value,
                                    self.times.ctypes.data], np.uint64)
        self._args = (ctypes.c_void_p(self._addresses.ctypes.data), ctypes.c_double(ctrl.backend.feasibility_tol))
        #: True when the step data hold zero references (a step without references then writes none; the
        #: controller clears it before a call that writes references)
        self.zero_refs_written = True
        #: True when the call itself shifts the plan and evaluates the stage function (``evaluation="jit"``):
        #: :meth:`follow` then replaces :meth:`linearize`
        self.shifts = self._entry is not None
        self._check()
        #: the step as one call (``StepCall``: ``(t0, x, d)``, or ``(t0, x, d, x_ref, u_ref, u_prev)``, returning
        #: the accepted step's :class:`~ltvmpc.controller.Plan`), or None for a compiled model, whose stage
        #: function CasADi's virtual machine evaluates in Python before the call. Its ``time_limit`` is the
        #: controller's (:attr:`~ltvmpc.LTVMPC.time_limit` sets it).
        self.call: Any = None
        if self.constant or self._entry is not None:
            from ._stepcall import StepCall
            from .controller import Plan
            lay = self.layout
            fn = int(ctypes.cast(self._call, ctypes.c_void_p).value or 0)
            # (the address table and the acceptance tolerance of the ctypes call's arguments)
            self.call = StepCall(fn, int(self._addresses.ctypes.data), self._args[1].value, nx, nd, N,
                                 lay["x"].start, lay["D"].start, nu, lay["x_ref"].start, lay["u_ref"].start, self.v,
                                 self.stats, self._info, self.times, self._u, self.X, self.U, Plan,
                                 plan_template(ctrl.plan_context),
                                 np.inf if ctrl.time_limit is None else float(ctrl.time_limit))

    def tables(self) -> dict[str, np.ndarray]:
        """Copies of the call's tables and of the initial contents of its buffers, by the names of
        ``ltvmpc_native_step``'s comment in ``solvers/riccati_ipm.c``: ``sdims``, ``reset_dst``, ``dst``,
        ``src``, ``b_src``, ``h_src``, ``hard``, ``iu0``, ``reset_val``, ``coef``, ``T`` (the stage values'
        constant parts and the constant linear cost, as built), ``box`` (2, nu), ``ix``, ``iu``, ``i_slack``,
        ``slack_scales``, ``res_size`` (entries of the stage function's result). For code generation
        (:mod:`ltvmpc.export`); changing a copy changes nothing here."""
        names = {"sdims": self._sdims, "reset_dst": self._reset_dst, "dst": self._dst, "src": self._src,
                 "b_src": self._b_src, "h_src": self._h_src, "hard": self._hard, "iu0": self._iu0,
                 "reset_val": self._reset_val, "coef": self._coef, "T": self._T, "box": self._box, "ix": self._ix,
                 "iu": self._iu, "i_slack": self._is, "slack_scales": self._slack_scales}
        out = {k: np.array(v) for k, v in names.items()}
        out["res_size"] = np.array([self._res.size], np.int64)
        return out

    def working_set(self) -> list[np.ndarray]:
        """Every array the native call reads or writes (each once): this step's maps and buffers, the address
        tables, and the stage map's (:meth:`~ltvmpc.solvers.riccati_stages.StageMap.native_arrays`). All of them lie
        in the stage map's :class:`~ltvmpc.arena.Arena` except the stage function's own argument and result
        buffers (``evaluation="jit"`` or ``"compiled"``)."""
        seen: set = set()
        out = []
        for a in [*self._keep, self._sdims, self._sp, self._addresses, self.v, self.times, *self._sm.native_arrays()]:
            key = (a.ctypes.data, a.nbytes)
            if key not in seen:
                seen.add(key)
                out.append(a)
        return out

    # ------------------------------------------------------------------ the reference assembly
    def _refs(self, v: np.ndarray) -> References:
        m = self.ctrl.model
        return references_in(v, self.layout, self.ctrl.N, m.nx, m.nu)

    def _vectors(self, data: Any, v: np.ndarray) -> np.ndarray:
        """``[b, q, h]`` of the reference assembly of stage data ``data`` with the references in ``v``."""
        qp = self.ctrl.qp.assemble(data, self._refs(v))
        return np.concatenate([qp.b, qp.q, qp.h])

    def _check(self) -> None:
        """Run the native maps at a random point (random state, forecast, references and, for a compiled model,
        trajectory) and compare the QP's vectors (from which the call also reads stage 0's hard rows) with the
        reference assembly. With the stage function called by the call itself, twice: without a previous plan
        and with a random one, whose shift must be ``LTVMPC.trajectory``'s."""
        ctrl, L, N, m = self.ctrl, self.ctrl.qp, self.ctrl.N, self.ctrl.model
        rng = np.random.default_rng(0)
        v = 0.1 * rng.standard_normal(self.n_v)
        x, D = v[self.layout["x"]], v[self.layout["D"]].reshape(N, m.nd)
        refs = self._refs(v)
        previous = SimpleNamespace(X=x + 0.05 * rng.standard_normal((N + 1, m.nx)),
                                   U=0.05 * rng.standard_normal((N, m.nu)))
        self.v[:] = v
        self.zero_refs_written = False
        for prev in ((None, previous) if self._entry is not None else (previous,)):
            Xbar, Ubar, _ = ctrl.trajectory(x, refs, previous=prev)
            qp = L.assemble(ctrl.stage_data(x, Xbar, Ubar, D), refs)
            want = np.concatenate([qp.stage_values, qp.b, qp.q, qp.h])
            Dc = D if D.shape[1] else self.ctrl.no_disturbance
            if self._entry is not None:  # (the call shifts prev and evaluates the stage function)
                self.follow(prev)
            elif self._fn is not None:  # (the stage function along Xbar, Ubar, into the result buffer the call reads)
                self._fn.evaluate(x, Xbar, Ubar, Dc)
            # (a negative tolerance: the solve runs, nothing is accepted)
            if self._call(self._args[0], ctypes.c_double(-1.0)) == 3:
                raise ConfigurationError("native step: the stage function's C entry point failed")
            got = self._T
            scale = 1.0 + np.abs(want).max()
            if got.shape != want.shape or not np.allclose(got, want, rtol=AFFINE_CHECK_TOL,
                                                          atol=AFFINE_CHECK_TOL * scale):
                bad = int(np.argmax(np.abs(got - want))) if got.shape == want.shape else -1
                raise ConfigurationError(f"native step: the native QP vectors disagree with the assembly (entry {bad})")
            if self._entry is not None and self._fn is not None:
                arg = np.concatenate([x, Xbar.ravel(), Ubar.ravel(), Dc.ravel()])
                if not np.array_equal(self._fn.arg, arg):
                    raise ConfigurationError("native step: the shifted trajectory disagrees with LTVMPC.trajectory")
        self.seen = _NOTHING_SEEN

    # ------------------------------------------------------------------ per step
    def reset(self) -> None:
        """Forget the plan the call last wrote (every solve starts cold; the only state kept between steps is
        the plan to shift, which :meth:`follow` takes from the controller, None after its reset)."""
        self.seen = _NOTHING_SEEN

    def follow(self, plan: Any) -> None:
        """Make the call shift ``plan`` (the controller's last plan: ``X (N+1, nx)``, ``U (N, nu)``, or None
        before the first step): nothing to do when it is the plan of the last accepted call, else its states and
        inputs are copied in."""
        if plan is self.seen:
            return
        self.seen = plan
        if plan is None:
            self._sdims[_HAS_PLAN] = 0
        else:
            self.X[:], self.U[:] = plan.X, plan.U
            self._sdims[_HAS_PLAN] = 1

    def accepted(self, plan: Any) -> None:
        """Record that ``plan`` is the one the last accepted call wrote into :attr:`X`, :attr:`U` (the call
        itself marked them as a plan to shift: no NumPy write here, which costs several microseconds when the
        step starts with cold caches)."""
        self.seen = plan

    def warm(self) -> None:
        """Make the one call (:attr:`call`) once more on the data of the last step, then put back what the
        next step reads: the plan to shift (:attr:`X`, :attr:`U` and the call's flag that they hold one). Every
        solve starts cold and every other buffer is written afresh by each call, so the next step's plan is the
        one it would have been without this call; its code and data are then in the caches. Before the first
        step the data are zeros (a failed call is ignored: nothing is kept from it)."""
        if self.call is None:
            raise ConfigurationError("native step: warm() needs the one-call step (StepCall), which this "
                                     "controller's stage function does not take")
        X, U, x, D = self._warm
        X[...] = self.X
        U[...] = self.U
        has = int(self._sdims[_HAS_PLAN])
        lay = self.layout
        x[...] = self.v[lay["x"]]
        if D is not None:
            D.ravel()[...] = self.v[lay["D"]]
        try:  # (the call writes x, D back unchanged and keeps the references the last step left in the data)
            self.call(time.perf_counter(), x, D)
        finally:
            self.X[...] = X
            self.U[...] = U
            self._sdims[_HAS_PLAN] = has

    def plan_parts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, int]:
        """``(u (nu,), X (N+1, nx), U (N, nu), largest slack, QP objective, solver iterations)`` of the plan
        after :meth:`run` returned 0 (arrays copied: the next call overwrites the buffers)."""
        info = self._info.tolist()  # (one conversion for both numbers)
        return self._u.copy(), self.X.copy(), self.U.copy(), float(self.stats[0]), info[7], int(info[0])

    def linearize(self, x: np.ndarray, D: np.ndarray, refs: References) -> None:
        """For a compiled model: its stage function at ``x``, along the controller's previous plan shifted one
        stage (``LTVMPC.trajectory``, written straight into the function's argument buffer) with the
        forecast ``D (N, nd)``, into the result buffer the call reads."""
        assert self._fn is not None
        ax, aX, aU, aD = self._args_in
        ax[:] = x
        self.ctrl.trajectory(x, refs, out=(aX, aU))
        if D.shape[1]:  # (without disturbances the buffer's D part stays zero: nothing writes it)
            aD[:] = D
        self._fn.eval()

    def load(self, x: np.ndarray, D: np.ndarray, refs: References, box: tuple[np.ndarray, np.ndarray]) -> None:
        """Write one step's validated data into the native buffers: ``x (nx,)``, ``D (N, nd)``, ``refs`` and
        the input box ``(lo, hi)`` (a compiled model is then linearised by :meth:`linearize`)."""
        v, lay = self.v, self.layout
        v[lay["x"]] = x
        if D.size:
            v[lay["D"]] = D.ravel()
        if refs is self.ctrl.qp.zero_references:  # the shared zero references: written once
            if not self.zero_refs_written:
                self.clear_references()
        else:
            write_references(v, lay, refs)
            self.zero_refs_written = False
        if self.ctrl.du_max is not None:
            self._box[0], self._box[1] = box

    def clear_references(self) -> None:
        """Write zero references into the step data (once after a step with references: ``StepCall`` called
        with ``(x, d)`` writes only ``x`` and the forecast)."""
        self.v[self.layout["D"].stop:] = 0.0
        self.zero_refs_written = True

    def run(self) -> int:
        """The native call on the loaded data: 0 solved and accepted (``self.z`` the QP's solution, the
        applied input in :attr:`u`, the plan's states and inputs in :attr:`X`, :attr:`U`, its largest slack in
        :attr:`stats`), 1 solved but the input needs the controller's check, 2 not solved by the default start,
        3 the stage function failed. :attr:`times` holds the seconds outside and inside the interior point."""
        return int(self._call(*self._args))

    @property
    def u(self) -> np.ndarray:
        """The accepted first input (a copy), after :meth:`run` returned 0."""
        return self._u.copy()

    @property
    def info(self) -> np.ndarray:
        """The solver's info (see ``riccati_solve``): iterations, mu, residuals, status, violation, gradient
        scale, objective."""
        return self._info
