"""The whole controller step in one native call, for a :class:`~ltvmpc.LinearModel` solved by ``riccati``.

For a linear model every vector of the horizon QP (the stage values the solver reads, the equality
right-hand side ``b``, the linear cost ``q``, the row bounds ``h``) and stage 0's hard rows at the measured
state are *affine* in the step's data

    ``v = [x (nx), D (N nd), x_ref ((N+1) nx), u_ref (N nu), u_prev (nu)]``

(the state, the disturbance forecast, the references and the previous input). :class:`NativeStep` derives
that affine map from the Python assembly itself (:meth:`~ltvmpc.problem.HorizonQP.assemble` and
:meth:`~ltvmpc.problem.HorizonQP.stage0_rows`, evaluated at ``v = 0`` and at every unit vector), checks it at
a random ``v`` and keeps its nonzero terms. A step is then one C call (``ltvmpc_affine_step`` in
``solvers/riccati_ipm.c``): the QP's varying entries from ``v``, the solve with the default start, and the
acceptance of the first input (within the box and stage 0's hard rows); Python validates the arguments and
builds the :class:`~ltvmpc.controller.Plan`. The Python step stays the reference: whatever the native call
does not accept outright (no convergence from the default start, an input to project onto the hard rows, a
time limit exceeded) is handed to it, so the plan is the reference path's in every case
(``tests/test_native_step.py``).
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from .exceptions import ConfigurationError
from .stages import References

#: relative agreement of the derived affine map with the assembly at a random point, checked at construction
AFFINE_CHECK_TOL = 1e-9


def native_step_unavailable(ctrl: Any) -> str | None:
    """Why ``ctrl`` (an :class:`~ltvmpc.LTVMPC`) cannot take its steps in one native call, or None when it can."""
    from .solvers.riccati import RiccatiBackend
    if ctrl.evaluation != "constant":
        return f"the model is not a LinearModel (evaluation={ctrl.evaluation!r}; 'constant' is needed)"
    if type(ctrl.backend) is not RiccatiBackend:
        return f"solver {ctrl.backend.name!r} is not 'riccati'"
    if ctrl.iterations != 1:
        return f"iterations={ctrl.iterations} (the native step solves one QP)"
    if ctrl.formulation != "sparse":
        return f"formulation={ctrl.formulation!r} (riccati's is 'sparse')"
    return None


class NativeStep:
    """The affine map of one controller's horizon QP and the buffers of its native step (built once).

    ``ctrl`` is an :class:`~ltvmpc.LTVMPC` for which :func:`native_step_unavailable` is None. Raises
    :class:`~ltvmpc.ConfigurationError` when the solver's stage map has no C gather for this structure or the
    assembly turns out not to be affine (neither happens for a LinearModel: the check guards the derivation).
    """

    def __init__(self, ctrl: Any) -> None:
        reason = native_step_unavailable(ctrl)
        if reason is not None:
            raise ConfigurationError(f"native step: {reason}")
        self.ctrl = ctrl
        L, m, N = ctrl.qp, ctrl.model, ctrl.N
        nx, nu, nd = m.nx, m.nu, m.nd
        #: ``{name: slice}`` of the step data vector ``v``
        sizes = {"x": nx, "D": N * nd, "x_ref": (N + 1) * nx, "u_ref": N * nu, "u_prev": nu}
        self.layout: dict[str, slice] = {}
        o = 0
        for name, size in sizes.items():
            self.layout[name] = slice(o, o + size)
            o += size
        self.n_v = o
        self._hard = ctrl._hard_index
        # the riccati backend's stage map for this structure, and its one-call solve reading the stage values
        qp0, _ = self._evaluate(np.zeros(self.n_v))
        sm = ctrl.backend.stage_map(qp0)
        if not hasattr(sm, "_A"):
            sm._buffers()
        if sm._fill is None:
            raise ConfigurationError("native step: the riccati stage map has no C gather for this structure")
        self._sm = sm
        parts, Gu0 = self._vectors(np.zeros(self.n_v))
        self._offsets = np.cumsum([0] + [len(a) for a in parts[:-1]])
        T0 = np.concatenate(parts)
        # the affine map, column by column from the assembly
        cols = []
        for i in range(self.n_v):
            e = np.zeros(self.n_v)
            e[i] = 1.0
            Ti, Gi = self._vectors(e)
            if Gi.shape != Gu0.shape or not np.array_equal(Gi, Gu0):
                raise ConfigurationError("native step: stage 0's hard-row coefficients depend on the step data")
            cols.append(np.concatenate(Ti) - T0)
        S = np.array(cols).T if cols else np.zeros((T0.size, 0))
        S[np.abs(S) <= 1e-15 * (1.0 + np.abs(T0[:, None]))] = 0.0  # (rounding of the differences)
        rng = np.random.default_rng(0)
        v = rng.standard_normal(self.n_v)
        Tv = np.concatenate(self._vectors(v)[0])
        if not np.allclose(Tv, T0 + S @ v, rtol=AFFINE_CHECK_TOL, atol=AFFINE_CHECK_TOL * (1.0 + np.abs(Tv).max())):
            raise ConfigurationError("native step: the horizon QP is not affine in the step data")
        dst, src = np.nonzero(S)
        self._reset_dst = np.unique(dst).astype(np.int64)
        self._reset_val = T0[self._reset_dst].copy()
        self._dst, self._src = dst.astype(np.int64), src.astype(np.int64)
        self._coef = S[dst, src].copy()
        self._T = T0  # the working vectors [stage values | b | q | h | h0]; constant entries stay as they are
        self._Gu0 = np.ascontiguousarray(Gu0, dtype=np.float64).reshape(-1, nu) if Gu0.size else np.zeros((0, nu))
        self.v = np.zeros(self.n_v)
        self._box = np.empty((2, nu))
        self._box[0], self._box[1] = ctrl._input_box(ctrl.qp.zero_references.u_prev)
        self._iu0 = np.ascontiguousarray(L.iu[0], dtype=np.int64)
        self.z = np.zeros(L.n)
        self._u = np.zeros(nu)
        self._info = sm._info
        self.times = np.zeros(2)
        self._keep = [self._reset_dst, self._dst, self._src, self._reset_val, self._coef, self._T, self._box[0],
                      self._box[1], self._Gu0, self._iu0, self.z, self._u]
        self._sp = np.array([a.ctypes.data for a in self._keep], dtype=np.uint64)
        o_ext, o_b, o_q, o_h, o_h0 = (int(x) for x in self._offsets)
        self._sdims = np.array([self.n_v, T0.size, self._reset_dst.size, self._dst.size, o_b, o_q, o_h, o_h0, o_ext,
                                nu, self._Gu0.shape[0], L.n], dtype=np.int64)
        _, dims, ptrs, info = sm._ext_call
        self._fn = sm._lib.affine_step
        self._addresses = np.array([self._sdims.ctypes.data, self._sp.ctypes.data, self.v.ctypes.data, dims.value,
                                    ptrs.value, ctrl.backend.start_addresses[0].value, info.value,
                                    self.times.ctypes.data], dtype=np.uint64)
        self._args = (ctypes.c_void_p(self._addresses.ctypes.data), ctypes.c_double(ctrl.backend.feasibility_tol))
        self._zero_refs_written = True  # v holds zero references

    def _evaluate(self, v: np.ndarray) -> tuple[Any, tuple[np.ndarray, np.ndarray] | None]:
        """The reference assembly at step data ``v``: ``(QP, stage 0's rows (Gu, h) or None)``."""
        ctrl, N, m = self.ctrl, self.ctrl.N, self.ctrl.model
        lay = self.layout
        x = v[lay["x"]]
        D = v[lay["D"]].reshape(N, m.nd)
        X, U = v[lay["x_ref"]].reshape(N + 1, m.nx), v[lay["u_ref"]].reshape(N, m.nu)
        refs = References(X.copy(), U.copy(), v[lay["u_prev"]].copy(), not (X.any() or U.any()))
        data = ctrl.stage_data(x, np.zeros((N + 1, m.nx)), np.zeros((N, m.nu)), D)  # (a constant model's)
        rows = ctrl.qp.stage0_rows(data, x) if m.ng else None
        return ctrl.qp.assemble(data, refs), rows

    def _vectors(self, v: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """``([stage values, b, q, h, h0], Gu0)`` of the assembly at ``v`` (``h0``, ``Gu0``: stage 0's hard rows)."""
        qp, rows = self._evaluate(v)
        if rows is None:
            Gu0, h0 = np.zeros((0, self.ctrl.model.nu)), np.zeros(0)
        else:
            Gu0, h0 = rows[0][self._hard], rows[1][self._hard]
        return [np.array(qp.stage_values, float), np.array(qp.b, float), np.array(qp.q, float),
                np.array(qp.h, float), np.array(h0, float)], np.array(Gu0, float)

    def load(self, x: np.ndarray, D: np.ndarray, refs: References, box: tuple[np.ndarray, np.ndarray]) -> None:
        """Write one step's validated data into the native buffers: ``x (nx,)``, ``D (N, nd)``, ``refs`` and the
        input box ``(lo, hi)``."""
        v, lay = self.v, self.layout
        v[lay["x"]] = x
        if D.size:
            v[lay["D"]] = D.ravel()
        if refs is self.ctrl.qp.zero_references:  # the shared zero references: written once
            if not self._zero_refs_written:
                v[lay["x"].stop:] = 0.0
                self._zero_refs_written = True
        else:
            v[lay["x_ref"]] = refs.x.ravel()
            v[lay["u_ref"]] = refs.u.ravel()
            v[lay["u_prev"]] = refs.u_prev
            self._zero_refs_written = False
        if self.ctrl.du_max is not None:
            self._box[0], self._box[1] = box

    def run(self) -> int:
        """The native call on the loaded data: 0 solved and accepted (``self.z`` the QP's solution, the
        applied input in :attr:`u`), 1 solved but the input needs the controller's check, 2 not solved by the
        default start. :attr:`times` holds the seconds outside and inside the interior point."""
        return int(self._fn(*self._args))

    @property
    def u(self) -> np.ndarray:
        """The accepted first input (a copy), after :meth:`run` returned 0."""
        return self._u.copy()

    @property
    def info(self) -> np.ndarray:
        """The solver's info (see ``riccati_solve``): iterations, mu, residuals, status, violation, gradient
        scale, objective."""
        return self._info
