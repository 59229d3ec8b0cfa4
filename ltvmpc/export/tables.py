"""What an export needs of a controller: the check that it can be exported, and its tables.

:func:`export_tables` reads a controller's native step (:class:`~ltvmpc.native_step.NativeStep`, built anew
for the export through its public constructor and :meth:`~ltvmpc.native_step.NativeStep.tables`), the
riccati stage map's arrays (:meth:`~ltvmpc.solvers.riccati_stages.StageMap.native_arrays`, in the order of
``ltvmpc_riccati_qp``'s address table), the solver's starts
(:attr:`~ltvmpc.solvers.riccati.RiccatiBackend.start_options`), the fallback's gain ``K`` and the operating
point. :func:`export_unavailable` names the first setting the export does not support.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..exceptions import ConfigurationError

#: the names of the stage map's arrays, in the order of ``ltvmpc_riccati_qp``'s ``p`` (riccati_ipm.c)
SM_NAMES = ("A_take", "B_take", "gather", "iw", "Gd_src", "Gd_dst", "rowG", "poly_rows", "Gs_src", "Gs_dst",
            "D_const", "d_const", "h_poly", "poly_w", "Lt", "Pww", "x0", "A", "B", "c", "g", "D", "d", "C", "m",
            "H", "sub_row", "sub_stage", "Z", "work")
#: those of them that each solve writes (the workspace's buffers; the others are constant tables)
SM_BUFFERS = ("x0", "A", "B", "c", "g", "D", "d", "C", "Z", "work")


@dataclass
class ExportTables:
    """The data of one exported controller (copies; see :func:`export_tables`)."""

    N: int
    nx: int
    nu: int
    nd: int
    ts: float
    native: dict[str, np.ndarray]
    stage_map: dict[str, np.ndarray]
    dims: np.ndarray
    opts: list[tuple]
    K: np.ndarray
    x_op: np.ndarray
    u_op: np.ndarray
    accept_tol: float
    feasibility_tol: float
    layout: dict[str, slice]
    #: ``"constant"`` (a LinearModel's stage data) or ``"compiled"`` (the stage function, generated as C)
    kind: str
    stage_function: Any = None
    #: for a LinearModel: ``(A, B, c, E)`` of its stage 0, the fallback's rollout (as ``LinearModel.step``)
    linear_step: tuple | None = None
    model_step: Any = None
    extra: dict = field(default_factory=dict)


def export_unavailable(ctrl: Any) -> str | None:
    """Why ``ctrl`` cannot be exported as C (the setting, in words), or None when it can."""
    from ..controller import LTVMPC
    from ..models.linear import LinearModel
    from ..solvers.riccati import RiccatiBackend
    from ..compiled import supports_compilation
    if not isinstance(ctrl, LTVMPC):
        return (f"the export takes an LTVMPC (solver='riccati'), got {type(ctrl).__name__} (a wrapper such as the "
                f"offset-free observer is not exported)")
    if ctrl.scaling is not None:
        return ("x_scale/u_scale: the export takes an unscaled controller (the exported C step has no conversion "
                "at its boundary); build it with x_scale=None, u_scale=None")
    if type(ctrl.backend) is not RiccatiBackend:
        return f"solver={ctrl.solver_name!r}: the export takes solver='riccati' only"
    if ctrl.iterations != 1:
        return f"iterations={ctrl.iterations}: the export takes the real-time iteration (iterations=1) only"
    if ctrl.formulation != "sparse":
        return f"formulation={ctrl.formulation!r}: the export takes formulation='sparse'"
    if ctrl.time_limit is not None:
        return f"time_limit={ctrl.time_limit!r}: the exported step has no clock (use time_limit=None)"
    if ctrl.R_delta is not None or ctrl.du_max is not None:
        return "R_delta/du_max: the export (solver 'riccati') takes no input-rate terms"
    model = ctrl.model
    if not isinstance(model, LinearModel) and not supports_compilation(model):
        return (f"model {type(model).__name__} has only a numeric f (no f_symbolic, or no step_symbolic for its own "
                f"step, or no constraints_symbolic): the export generates the stage function from the symbolic "
                f"model")
    if ctrl.evaluation not in ("constant", "compiled", "jit"):
        return (f"evaluation={ctrl.evaluation!r}: build the controller with evaluation='jit' or 'compiled' (or "
                f"'auto' for a LinearModel)")
    if isinstance(model, LinearModel) and ctrl.evaluation != "constant":
        return f"evaluation={ctrl.evaluation!r} for a LinearModel: use evaluation='auto' (its constant stage data)"
    from ..native_step import native_step_unavailable
    why = native_step_unavailable(ctrl)
    if why is not None:
        return f"the native step is unavailable: {why}"
    return None


def export_tables(ctrl: Any) -> ExportTables:
    """The tables of ``ctrl``'s export; raises :class:`ConfigurationError` naming the setting when it cannot be
    exported (:func:`export_unavailable`). Builds a second native step of the controller (its own buffers; the
    controller is not changed) and, for a nonlinear model, the compiled stage function anew (``jit``'s library
    comes from the cache)."""
    why = export_unavailable(ctrl)
    if why is not None:
        raise ConfigurationError(f"cannot export this controller as C: {why}")
    from ..compiled import CompiledStep
    from ..native_step import NativeStep
    from ..solvers.base import ACCEPT_TOL
    model, L = ctrl.model, ctrl.qp
    ns = NativeStep(ctrl)
    native = ns.tables()
    sm = ctrl.backend.stage_map(L.assemble(L.zero_stage_data()))
    arrays = sm.native_arrays()
    if len(arrays) < len(SM_NAMES) + 2:
        raise ConfigurationError("cannot export this controller as C: the riccati stage map has no C gather")
    smap = {name: np.array(a) for name, a in zip(SM_NAMES, arrays)}
    dims = np.array(arrays[len(SM_NAMES)], np.int64)
    x_op, u_op = (np.asarray(a, float).copy() for a in ctrl.operating_point[:2])
    t = ExportTables(N=ctrl.N, nx=model.nx, nu=model.nu, nd=model.nd, ts=float(model.ts), native=native,
                     stage_map=smap, dims=dims, opts=[tuple(float(v) for v in o) for o in ctrl.backend.start_options],
                     K=np.array(ctrl.K, float), x_op=x_op, u_op=u_op, accept_tol=float(ACCEPT_TOL),
                     feasibility_tol=float(ctrl.backend.feasibility_tol), layout=dict(ns.layout),
                     kind="constant" if ctrl.evaluation == "constant" else "compiled")
    if t.kind == "constant":
        A, B, c, E = (np.array(a, float) for a in model.stage(0))
        t.linear_step = (A, B, c, E)
    else:
        import casadi as ca
        t.stage_function = CompiledStep(L, None, jit=ctrl.evaluation == "jit").stage_function
        nd = max(model.nd, 1)
        x, u, d = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("d", nd)
        t.model_step = ca.Function("model_step", [x, u, d], [ca.vertcat(*model.step_symbolic(x, u, d, ca))])
    return t
