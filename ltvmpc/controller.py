"""LTV-MPC: relinearise along the shifted previous plan, solve one sparse conic QP, apply the first input.

Data flow of :meth:`LTVMPC.step` (one control step), with the module that owns each part::

    x, D, references -> trajectory (previous plan shifted one stage; first step: x held, u = u_ref)
         -> StageData (stages.py; NumPy, or one compiled call: compiled.py)
         -> HorizonQP.assemble / Condensed.build (problem.py: values into a fixed sparsity pattern)
         -> backend.solve (solvers/) -> acceptance of the first input or the safe fallback
            (controller_base.py) -> Plan (plan.py); with iterations > 1 the line search of sqp.py

A fast path chosen at construction (fast_path.py: native_step.py, condensed_step.py) takes a whole step; any
step it does not accept goes through the Python step. The docs page "How a step flows" draws it all.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .controller_base import COND_LIMIT, ControllerBase, busy_error
from .exceptions import ConfigurationError
from .fast_path import FastPathMixin, fast_path
from .plan import Controller, Plan
from .problem import HorizonQP
from .qp import ConicQP
from .solvers import Backend, QPSolution, get_backend
from .solvers import base as _solver_base
from .sqp import backtrack, merit_of, rollout_merit
from .sqp_compiled import compiled_merit
from .stages import References, StageData, constant_stages, linearize_stages
from .validation import as_vector, positive, positive_int
from .outputs import OutputCost
from .weights import RuntimeWeights

if TYPE_CHECKING:
    from .condensed_step import CondensedStep
    from .models.base import Model
    from .native_step import NativeStep

__all__ = ["LTVMPC", "Plan", "Controller", "ControllerBase", "COND_LIMIT"]

class _BackendRaised(Exception):
    """Carries an exception the backend raised (as ``__cause__``) past the step's catch of the model's faults:
    a backend reports a solver's failure as a status, so what it raises is meant to leave the step."""


#: the default of ``LTVMPC.trajectory``'s ``previous``: the controller's own last plan
_OWN_PLAN = object()


class LTVMPC(FastPathMixin, RuntimeWeights, ControllerBase):
    """Linear-time-varying MPC on a sparse conic QP with a swappable solver backend.

    At every :meth:`step` the model is linearised along the previous plan shifted one stage, and one QP
    (or, with ``iterations > 1``, a few) is solved for

    ``sum_k (x_k - x_ref_k)' Q_k (x_k - x_ref_k) + (u_k - u_ref_k)' R_k (u_k - u_ref_k) + du_k' R_delta du_k
    [+ (y_k - y_ref_k)' W_k (y_k - y_ref_k)] + sigma (x_N - x_ref_N)' P (x_N - x_ref_N) + slack penalties``,
    with ``du_k = u_k - u_{k-1}`` and ``y_k`` the model's outputs (with ``W``),

    subject to the linearised dynamics, the input bounds (hard), the state bounds (soft or hard), the path
    rows ``g(x, u, d) <= 0`` (soft or hard), optional rate bounds ``|du_k| <= du_max`` and an optional soft
    terminal ellipse ``(x_N - x_ref_N)' P (x_N - x_ref_N) <= beta``.

    Parameters
    ----------
    model : Model
        Prediction model (your own :class:`~ltvmpc.models.Model` subclass, or e.g.
        :class:`~ltvmpc.uam.UAMPipeModel`).
    horizon : int
        Prediction horizon ``N`` (stages), >= 1.
    Q : array (nx,), (nx, nx) or (N, nx, nx)
        State weight (symmetric positive semidefinite; a vector is a diagonal), held over the horizon or one per
        stage ``k = 0..N-1`` (``Q_k``). Default identity. The terminal LQR (``P``, ``K``) uses the last, ``Q_{N-1}``.
    R : array (nu,), (nu, nu) or (N, nu, nu)
        Input weight (symmetric positive definite), held or per stage like ``Q``. Default identity.
    sigma : float
        Terminal cost scale (default 1: the LQR cost-to-go).
    beta : float or None
        Terminal ellipse level ``x' P x <= beta`` around ``x_ref_N`` (soft, exact L1 penalty); default
        ``None``: no terminal set.
    P : array (nx, nx), optional
        Terminal weight; when given no DARE is solved. Default the DARE solution of the model linearised at
        ``operating_point``.
    solver : str or Backend
        Backend name (see ``ltvmpc solvers``) or an instance.
    slack_weight : float
        L1 penalty on slacks of soft rows (state bounds, soft path rows, terminal ellipse); exact when it
        exceeds the constraints' multipliers.
    slack_quadratic : float
        Extra quadratic slack penalty ``s^2 / 2`` (zero slope at 0, so exactness is kept; helps ADMM/ALM solvers).
    polygon_facets : int
        Facets of the inscribed polygon used by QP-only backends for the terminal ellipse.
    iterations : int
        QPs per step, at most: 1 is the real-time iteration; more make a sequential QP method that
        converges to the NMPC's solution (see ``globalization``, :attr:`Plan.converged`).
    tol : float
        Stop iterating when the predicted inputs and states change by less than ``tol`` (max norm).
    globalization : str
        For ``iterations > 1``: ``"line_search"`` (default) keeps dynamically feasible iterates (the model
        simulated along the inputs) and backtracks along each later QP's input step until an exact-penalty
        merit function (cost, soft-row penalties with the QP's slacks, ``slack_weight`` times the hard rows'
        violations) does not increase; it stops when the QP's step is below ``tol``, or when no step
        decreases the merit (converged if the step is below ``sqrt(tol)``). ``"none"`` takes every full
        step (which can cycle near active constraints).
    solver_options : dict, optional
        Settings passed to the backend's solver.
    time_limit : float, optional
        Per-step solver time limit (s). A solve that takes longer counts as failed (status
        ``"time_limit (...)"``, with the solver's own status) and the safe fallback input is applied. It is also
        the backend's time budget (:meth:`~ltvmpc.solvers.Backend.set_time_budget`): every solver and retry
        chain stops within it (OSQP, Clarabel and DAQP by their own time limits, PIQP and ProxSuite by an
        iteration limit sized from their measured time per iteration, riccati and qpsolvers by stopping
        their retries). Default None: no limit, and a budget of
        :data:`~ltvmpc.solvers.base.DEFAULT_BUDGET_SAMPLES` sample times.
    formulation : str
        ``"sparse"`` (states kept as variables, banded QP; linear cost in N) or ``"condensed"`` (states
        eliminated, dense QP in the inputs and slacks; for short horizons and dense solvers such as
        ``daqp``, ``quadprog``, ``qpsolvers:proxqp``).
    evaluation : str
        How the per-step stage data are computed: ``"compiled"`` (one CasADi function with exact
        derivatives, built once from the model's ``f_symbolic``/``constraints_symbolic``, see
        :mod:`ltvmpc.compiled`), ``"numpy"`` (the model's ``linearize_all``), ``"auto"`` (a
        :class:`~ltvmpc.LinearModel`'s stage data built once at construction, reported as
        ``evaluation == "constant"``; else compiled when the model supports it), or ``"jit"`` (compiled,
        then generated as C and built with the system's C compiler, cached on disk; the first build takes a
        few seconds). All give the same QP (checked at construction).
    operating_point : tuple, optional
        ``(x, u)`` or ``(x, u, d)`` where the DARE for ``P`` is solved (an equilibrium, e.g. a hover
        thrust). Default the model's ``operating_point``, else the origin.
    R_delta : array (nu, nu) or (nu,), optional
        Input-rate weight on ``u_k - u_{k-1}`` (``u_{-1}``: the input applied at the previous step).
    du_max : float or array (nu,), optional
        Hard bound on ``|u_k - u_{k-1}|`` per input and step (``inf``: none for that input).
    soft_state_bounds : bool or array of bool (nx,), optional
        Which state bounds are soft; default the model's ``soft_state_bounds`` (all soft unless it says).
    terminal_constraints : bool
        Also impose the path rows at the terminal state ``x_N`` (with ``u_{N-1}`` held).
    native_step : bool or None
        Take each step by a fast path instead of the general Python step, where one applies (with
        ``iterations=1``):

        * one native call (:mod:`ltvmpc.native_step`), with ``solver="riccati"`` and stage data from a
          :class:`~ltvmpc.LinearModel` or the compiled stage function (``evaluation`` ``"constant"``,
          ``"compiled"`` or ``"jit"``): the QP's vectors, the solve and the check of the first input in C;
        * maps built once (:mod:`ltvmpc.condensed_step`), for a :class:`~ltvmpc.LinearModel` with
          ``formulation="condensed"`` and ``solver="daqp"``: the condensed QP's vectors and the plan as
          matrix-vector products around one DAQP solve.

        Any step the fast path does not accept outright goes through the Python step, so the plans are the
        same. Default None: when possible (:attr:`native_step` says whether it is used); True: required
        (:class:`ConfigurationError` naming why not); False: never.
    W : array (ny,), (ny, ny) or (N, ny, ny), optional
        Output weight: adds ``sum_k (y_k - y_ref_k)' W_k (y_k - y_ref_k)``, ``y_k`` the model's
        :meth:`~ltvmpc.models.Model.outputs` at stage ``k = 0..N-1``, linearised along the trajectory like the
        dynamics (Gauss-Newton, :mod:`ltvmpc.outputs`); either formulation, not the fast paths (``native_step``).
    on_model_error : str
        ``"fallback"`` (default): an exception raised inside :meth:`step` by the model's own code (or by
        anything else once the arguments are checked), or a wrong shape it returns, gives the safe fallback
        input, with the exception in ``plan.status`` and ``plan.fallback`` and one
        :class:`~ltvmpc.exceptions.ModelFaultWarning` per controller; ``"raise"``: the exception propagates,
        for debugging a model. Bad arguments to :meth:`step` always raise.
    x_scale, u_scale : array (nx,), (nu,), one number or ``"auto"``, optional (keyword only)
        Typical magnitudes of the states and inputs (or ``"auto"``), for a QP solved in scaled variables: see
        :class:`~ltvmpc.scaled_controller.ScaledLTVMPC` (then returned). Default None: no scaling.

    A controller serves one thread: :meth:`step`, :meth:`warm` and :meth:`reset` entered from a second thread
    while one runs raise :class:`ConfigurationError` (one controller per thread). It cannot be copied or
    pickled (it holds compiled code and solver workspaces): build another with the same arguments.
    """

    def __new__(cls, *args: Any, **kwargs: Any) -> LTVMPC:
        """With ``x_scale`` or ``u_scale``: a :class:`~ltvmpc.scaled_controller.ScaledLTVMPC`, else an LTVMPC."""
        if cls is LTVMPC and (kwargs.get("x_scale") is not None or kwargs.get("u_scale") is not None):
            from .scaled_controller import ScaledLTVMPC  # (only then: a plain controller never loads it)
            return super().__new__(ScaledLTVMPC)
        return super().__new__(cls)

    def __init__(self, model: Model, horizon: int = 7, Q: ArrayLike | None = None, R: ArrayLike | None = None,
                 sigma: float = 1.0, beta: float | None = None, P: ArrayLike | None = None,
                 solver: str | Backend = "clarabel", slack_weight: float = 1e3, slack_quadratic: float = 1.0,
                 polygon_facets: int = 16,
                 iterations: int = 1, tol: float = 1e-8, solver_options: dict | None = None,
                 time_limit: float | None = None, formulation: str = "sparse", evaluation: str = "auto",
                 operating_point: tuple | None = None, R_delta: ArrayLike | None = None,
                 du_max: ArrayLike | None = None, soft_state_bounds: bool | ArrayLike | None = None,
                 terminal_constraints: bool = False, globalization: str = "line_search",
                 native_step: bool | None = None, on_model_error: str = "fallback", W: ArrayLike | None = None, *,
                 x_scale: ArrayLike | str | None = None, u_scale: ArrayLike | str | None = None) -> None:
        if x_scale is not None or u_scale is not None:  # (LTVMPC(...) with a scale is a ScaledLTVMPC)
            raise ConfigurationError(f"x_scale/u_scale: LTVMPC takes them, its subclass {type(self).__name__} not")
        self._setup_common(model, horizon, Q, R, sigma, beta, P, slack_weight, slack_quadratic, operating_point,
                           R_delta, du_max, soft_state_bounds, terminal_constraints)
        self.iterations = positive_int(iterations, "iterations")
        #: the first step's trajectory to linearise along, given to :meth:`reset` (None: x held, u = u_ref)
        self._guess: tuple[np.ndarray | None, np.ndarray | None] | None = None
        if on_model_error not in ("fallback", "raise"):
            raise ConfigurationError(f"on_model_error must be 'fallback' or 'raise', got {on_model_error!r}")
        #: what a step does when the model raises (or returns a wrong shape) inside it: ``"fallback"`` applies
        #: the safe input (the exception in ``plan.status``, one ModelFaultWarning), ``"raise"`` re-raises
        self.on_model_error = on_model_error
        if globalization not in ("line_search", "none"):
            raise ConfigurationError(f"globalization must be 'line_search' or 'none', got {globalization!r}")
        self.globalization = globalization
        self.tol = positive(tol, "tol")
        # (the fast path, set below; the time limit's setter writes through to its one call)
        self._native: NativeStep | CondensedStep | None = None
        self.time_limit = time_limit
        if isinstance(solver, Backend):
            self.backend = solver
        elif isinstance(solver, str):
            self.backend = get_backend(solver, polygon_facets=polygon_facets, **dict(solver_options or {}))
        else:
            raise ConfigurationError(f"solver must be a backend name or a Backend, got {type(solver).__name__}")
        if (self.R_delta is not None or self.du_max is not None) and not getattr(self.backend, "stage_coupling",
                                                                                   True):
            raise ConfigurationError(
                f"solver {self.backend.name!r} takes no terms that couple neighbouring stages' inputs; R_delta "
                f"and du_max need another solver (e.g. piqp, clarabel, osqp)")
        self.qp = HorizonQP(model, self.N, self.Q_stages, self.R_stages, self.P, self.sigma, self.beta, self.slack_weight,
                            slack_quadratic=self.slack_quadratic, R_delta=self.R_delta, du_max=self.du_max,
                            soft_state=self.soft_state_bounds, terminal_rows=self.terminal_constraints,
                            cross_terms=W is not None)
        self.horizon_qp = self.qp
        #: the output cost (:mod:`ltvmpc.outputs`), or None without ``W``
        self.output_cost = None if W is None else OutputCost(model, self.qp, W)
        if formulation not in ("sparse", "condensed"):
            raise ConfigurationError(f"formulation must be 'sparse' or 'condensed', got {formulation!r}")
        if formulation not in getattr(self.backend, "formulations", ("sparse", "condensed")):
            raise ConfigurationError(
                f"solver {self.backend.name!r} takes formulation {' or '.join(map(repr, self.backend.formulations))}, "
                f"got formulation={formulation!r}")
        self.formulation = formulation
        #: the condensed form (:class:`~ltvmpc.condensed.Condensed`) with ``formulation='condensed'``, else None
        self.condensed = None
        if formulation == "condensed":
            from .problem import Condensed
            self.condensed = Condensed(self.qp)
        if evaluation not in ("auto", "compiled", "jit", "numpy"):
            raise ConfigurationError(f"evaluation must be 'auto', 'compiled', 'jit' or 'numpy', got {evaluation!r}")
        from .compiled import CompiledStep, supports_compilation, warn_auto_evaluation
        from .models.linear import LinearModel
        #: the compiled stage function (:class:`~ltvmpc.compiled.CompiledStep`), or None (NumPy or constant data)
        self.compiled = None
        #: a LinearModel's stage data, built once (``evaluation="constant"``): no relinearisation per step
        self._constant: StageData | None = None
        self._constant_E: tuple[np.ndarray, np.ndarray] | None = None  # (its disturbance terms E_k, F, if nd > 0)
        if isinstance(model, LinearModel) and evaluation == "auto":
            self._constant, self._constant_E = constant_stages(model, self.N, self.qp.terminal_rows)
        elif evaluation != "numpy":
            if supports_compilation(model):
                facets = None if getattr(self.backend, "native_cones", True) else self.backend.polygon_facets
                self.compiled = CompiledStep(self.qp, self.condensed, jit=evaluation == "jit",
                                              polygon_facets=facets)
            elif evaluation in ("compiled", "jit"):
                raise ConfigurationError(
                    f"evaluation={evaluation!r} needs a model with f_symbolic (or step_symbolic, for a model with "
                    f"its own step) and constraints_symbolic; {type(model).__name__} has not; use "
                    f"evaluation='auto' or 'numpy'")
        #: how the stage data is computed: ``"constant"`` (a LinearModel's, built once), ``"compiled"``,
        #: ``"jit"`` or ``"numpy"``
        self.evaluation = ("constant" if self._constant is not None else "numpy" if self.compiled is None
                           else "jit" if self.compiled.jit else "compiled")
        warn_auto_evaluation(model, evaluation, self.evaluation)  # (auto fell back to finite differences: say so)
        #: the sequential QP's merit and rollout compiled (:mod:`ltvmpc.sqp_compiled`), for ``iterations > 1``
        #: with a compiled or jit evaluation; None: :func:`ltvmpc.sqp.numpy_merit`
        self.compiled_merit = compiled_merit(self, self.compiled is not None)
        #: the zero forecast ``(N, 1)`` a model without disturbances passes to compiled functions
        self.no_disturbance = np.zeros((self.N, 1))
        self.backend.prepare(self.qp)  # native code is built now (ConfigurationError if it cannot be), never in step
        # every solve, with its retries, ends within the time limit, or without one within a few sample times
        samples = _solver_base.DEFAULT_BUDGET_SAMPLES  # (read now: None turns the default budget off)
        self.backend.set_time_budget(self.time_limit if self.time_limit is not None
                                     else None if samples is None else samples * model.ts)
        self._native_requested = native_step
        self._native = fast_path(self, native_step)
        #: whether steps take a fast path (one native call with solver 'riccati', see :mod:`ltvmpc.native_step`,
        #: or the condensed maps with solver 'daqp', see :mod:`ltvmpc.condensed_step`)
        self.native_step = self._native is not None
        # a step as one call of the extension (ltvmpc.native_step, StepCall), with or without references;
        # without them the shared zero references (riccati takes no rate terms, which would read the previous
        # input)
        self._step_call = getattr(self._native, "call", None)

    @property
    def time_limit(self) -> float | None:
        """Per-step solver time limit (s), or None (see the class's parameters). Set between steps, it changes
        which solves count as failed (validated: a positive number or None); the backend's time budget for
        its retries stays the one the constructor gave it."""
        return self._time_limit

    @time_limit.setter
    def time_limit(self, value: float | None) -> None:
        self._time_limit = None if value is None else positive(value, "time_limit (s)")
        call = getattr(self._native, "call", None)
        if call is not None:  # (the one call returns a step over the limit as its parts, for the fallback)
            call.time_limit = np.inf if self._time_limit is None else self._time_limit

    @property
    def solver_name(self) -> str:
        """Name of the backend in use."""
        return self.backend.name

    def reset(self, X: ArrayLike | None = None, U: ArrayLike | None = None) -> None:
        """Forget the previous plan and applied input. The next step linearises along ``x`` held and
        ``u = u_ref``, or along a guess of your own: ``X (N+1, nx)`` (its first row is replaced by the measured
        state) and ``U (N, nu)`` or ``(nu,)`` held, e.g. a steady state with a sensible input where ``u = 0``
        is a poor place to linearise (a reactor without feed). The guess serves the first step only (taken by
        the Python step; later steps shift their own plans). Raises :class:`~ltvmpc.ShapeError` /
        :class:`~ltvmpc.NonFiniteError` naming a bad guess, before anything changes."""
        N, m = self.N, self.model
        guess = (References.stack(X, "reset X", N + 1, m.nx), References.stack(U, "reset U", N, m.nu))
        with self.exclusive("reset()"):
            self._guess = None if X is None and U is None else guess
            super().reset()
            self.backend.reset()
            fast = getattr(self, "_native", None)  # (reset also runs during construction)
            if fast is not None:
                fast.reset()

    def export_c(self, folder: str | Path, *, name: str = "ltvmpc_ctrl", precision: str = "double",
                 test_steps: int = 40, seed: int = 0) -> Path:
        """Write this controller (``solver="riccati"``) as a self-contained C99 folder: ``NAME.h`` with a
        workspace of fixed size and ``NAME_step``, the interior point, the model's stage function, a Makefile
        whose ``make test`` replays ``test_steps`` steps recorded from this controller (the controller is
        reset before and after); see :func:`ltvmpc.export.export_c` and the docs' "Deploying as C" page.
        Raises :class:`~ltvmpc.ConfigurationError` naming a setting the export does not take."""
        from .export import export_c
        return export_c(self, folder, name=name, precision=precision, test_steps=test_steps, seed=seed)

    def next_qp(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
                u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None) -> ConicQP:
        """The sparse horizon QP that the next :meth:`step` from ``x`` solves first (linearised along the
        shifted previous plan), without solving it or changing the controller; to inspect a step or hand the
        same QP to another backend (``backend.solve(qp)``). Arguments as in :meth:`step`; a condensed
        controller solves the condensed form of this QP."""
        x = as_vector(x, "state x", self.model.nx)
        D = self.disturbance_stack(d)
        refs = self.references(x_ref, u_ref, u_prev)
        Xbar, Ubar, _ = self.trajectory(x, refs)
        qp = self.qp.assemble(self.stage_data(x, Xbar, Ubar, D), refs)
        return qp if self.output_cost is None else self.output_cost.fold(qp, Xbar, Ubar, D)

    def trajectory(self, x: np.ndarray, refs: References, out: tuple[np.ndarray, np.ndarray] | None = None,
                    previous: Any = _OWN_PLAN) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(Xbar (N+1, nx), Ubar (N, nu), warm)``: the previous plan shifted one stage (first step: ``x`` held,
        ``u = u_ref``); ``warm`` is False on the first step. Written into ``out = (Xbar, Ubar)`` when given
        (the compiled stage function's argument buffer, for the native step), else into new arrays.
        ``previous`` (anything with ``X (N+1, nx)``, ``U (N, nu)``, or None for none) stands in for the
        controller's own last plan, for the native step's check of its own shift."""
        N = self.N
        Xw, Ubar = (np.empty((N + 1, self.model.nx)), np.empty((N, self.model.nu))) if out is None else out
        plan = self._plan if previous is _OWN_PLAN else previous
        if plan is None:  # the first step: x held and u = u_ref, or the guess given to reset()
            Xg, Ug = (None, None) if self._guess is None or previous is not _OWN_PLAN else self._guess
            Xw[:] = x if Xg is None else Xg
            Xw[0] = x
            Ubar[:] = refs.u if Ug is None else Ug
            return Xw, Ubar, False
        X, U = plan.X, plan.U
        Xw[0], Xw[1:N], Xw[N] = x, X[2:], X[N]  # [x, x_2, ..., x_N, x_N]: the previous prediction shifted
        Ubar[:-1], Ubar[-1] = U[1:], U[-1]
        return Xw, Ubar, True

    def step(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
             u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None, Q: ArrayLike | None = None,
             R: ArrayLike | None = None, y_ref: ArrayLike | None = None, W: ArrayLike | None = None) -> Plan:
        """One control step from measured state ``x (nx,)``.

        Parameters
        ----------
        x : array (nx,)
            Measured state.
        d : array (nd,) or (N, nd), optional
            Disturbance forecast: held over the horizon, or one value per stage; default zero.
        x_ref : array (nx,) or (N+1, nx), optional
            State reference (held, or one per stage ``k = 0..N``); default zero. May change every step.
        u_ref : array (nu,) or (N, nu), optional
            Input reference (held, or one per stage); default zero.
        u_prev : array (nu,), optional
            Input applied before this step, for ``R_delta`` and ``du_max``; default the input this controller
            applied at its previous step (first step: ``u_ref[0]``, else the operating point's input, each
            clipped to the input box).
        Q, R : arrays (nx,)/(nx, nx)/(N, nx, nx) and (nu,)/(nu, nu)/(N, nu, nu), optional
            New stage weights from this step on (as the constructor's; None: the last given are held). Only the
            QP's values change; ``P`` stays the construction's.
        y_ref : array (ny,) or (N, ny), optional
            Output reference (held, or one per stage ``k = 0..N-1``); default zero. ``W`` (as the constructor's)
            changes the output weight from this step on. Both need the controller's output cost (``W=``).

        Returns a :class:`Plan` (read-only arrays); ``plan.u`` is safe to apply whatever the solver, or the
        model (see ``on_model_error``), did. Raises :class:`~ltvmpc.exceptions.ShapeError` /
        :class:`~ltvmpc.exceptions.NonFiniteError` naming a bad argument, and
        :class:`~ltvmpc.ConfigurationError` when another thread is inside this controller.
        """
        t_start = time.perf_counter()
        if not self.busy_lock.acquire(False):  # (the lock itself, not exclusive()'s object: 0.3 us, not 1.9 us)
            raise busy_error(type(self).__name__, "step()")
        previous = None
        try:
            if Q is not None or R is not None or y_ref is not None or W is not None or self.output_cost is not None:
                previous = self._reweight(Q, R, y_ref, W)  # (y_ref None: zero, as x_ref)
            return self._step(t_start, x, d, x_ref, u_ref, u_prev)
        except ConfigurationError:  # (a bad argument: ShapeError, NonFiniteError, ...)
            self._restore_weights(previous)  # (nothing changes on a refused step)
            raise
        except _BackendRaised as exc:  # (the backend's own exception, e.g. a benchmark's abort: passed on)
            raise exc.__cause__ from None  # type: ignore[misc]
        except Exception as exc:  # the model's own fault: the safe input, not a crashed loop
            if self.on_model_error == "raise":
                raise
            return self._fault_plan(exc, x, d, x_ref, u_ref, u_prev)
        finally:
            self.busy_lock.release()

    def _step(self, t_start: float, x: ArrayLike, d: ArrayLike | None, x_ref: ArrayLike | None,
              u_ref: ArrayLike | None, u_prev: ArrayLike | None) -> Plan:
        """:meth:`step` once the controller is held: the fast path's one call, else the Python step."""
        native = self._native is not None
        call = self._step_call
        if (self._guess is not None and self._plan is None) or self.iterations != 1:
            native, call = False, None  # (a first step along reset()'s guess, or iterations set to more than one
            # after construction, which the fast path does not take: the Python step)
        if call is not None:
            ns: Any = self._native  # (a NativeStep: only it has the one call)
            if ns.shifts and self._plan is not ns.seen:  # the call shifts another plan than its own last one
                ns.follow(self._plan)
            no_refs = x_ref is None and u_ref is None and u_prev is None
            if no_refs:
                if not ns.zero_refs_written:
                    ns.clear_references()
                # a Plan: accepted; None: an argument not in the call's form (validated below); int: not accepted
                out = call(t_start, x, d)
            else:
                ns.zero_refs_written = False  # (the call writes them, or leaves them to the Python step)
                out = call(t_start, x, d, x_ref, u_ref, u_prev)  # (riccati has no rate terms: no term reads u_prev)
            if type(out) is Plan:  # (built by the call, its times included, its arrays read-only copies)
                ns.seen = self._plan = out  # (the plan the call wrote into its buffers, to shift next)
                self._u_applied = out.u
                return out
            if type(out) is tuple:  # accepted, but the solve took longer than time_limit: the fallback
                # (references validated there, only for a step with them: the fallback's LQR law is around them)
                return self._native_accepted(out, x, d, self.horizon_qp.zero_references if no_refs else None, t_start,
                                             x_ref, u_ref, u_prev)
            native = out is None  # (a return code: the native call ran on these data, the Python step follows)
        x = as_vector(x, "state x", self.model.nx)
        D = self.disturbance_stack(d)
        refs = self.references(x_ref, u_ref, u_prev)
        box = self.input_box(refs.u_prev)
        if native:
            plan = self._native_plan(x, D, refs, box, t_start)
            if plan is not None:
                return plan
        Xbar, Ubar, shifted = self.trajectory(x, refs)
        t_lin = t_asm = t_sol = 0.0
        sol = None
        good = None  # (solution, qp, iteration, stage-0 rows, unpacked X, U, S) of the last successful iteration
        it = 0
        # the shifted previous plan as the solver's starting point, for backends that use one (a wrapping
        # backend declares what it wraps: FaultInjectingBackend, the benchmark suite's proxy)
        warm = (self.qp.pack(Xbar, Ubar, x_ref_N=None if refs.zero else refs.x[self.N])
                if shifted and self.backend.warm_start else None)
        statuses: list[str] = []
        step_norm, converged = 0.0, self.iterations == 1
        merit = np.inf  # (set by the first iteration before any comparison)
        for it in range(1, self.iterations + 1):
            t0 = time.perf_counter()
            qp, basis, rows, t1 = self._build_qp(x, Xbar, Ubar, D, refs)
            t2 = time.perf_counter()
            cond = self.condensed if basis is not None else None  # (a basis comes only from the condensed form)
            try:  # (a backend reports a solver's failure as a status; what it raises is meant to leave the step)
                sol = self.backend.solve(qp, warm if cond is None else cond.restrict(warm))
            except Exception as exc:
                raise _BackendRaised() from exc
            if cond is not None:
                if sol.ok and sol.z is not None:
                    sol.z = cond.expand(sol.z, basis, refs)
                    sol.info["objective"] = self.qp.objective(sol.z, refs) + (
                        0.0 if self.output_cost is None else self.output_cost.quadratic_value(sol.z))
            t3 = time.perf_counter()
            if self.time_limit is not None and t3 - t2 > self.time_limit:
                sol.status = f"time_limit ({t3 - t2:.3g} s > {self.time_limit:g} s; solver: {sol.status})"
            t_lin += t1 - t0
            t_asm += t2 - t1
            t_sol += t3 - t2
            statuses.append(sol.status)
            if not sol.ok or sol.z is None:
                converged = False  # (a failed later iteration leaves the last good QP solution, not converged)
                break
            X, U, S = self.qp.unpack(sol.z)
            good = (sol, qp, it, rows, (X, U, S))
            if self.iterations == 1:
                break
            step_norm = max(float(np.max(np.abs(U - Ubar))), float(np.max(np.abs(X - Xbar))))
            if it > 1 and step_norm < self.tol:
                converged = True
                break
            if it == self.iterations:
                break
            if self.globalization == "line_search":
                # iterates are dynamically feasible (the model simulated along the inputs), so the merit's
                # dynamics term vanishes and full steps near the solution are not rejected for their
                # second-order defect (the Maratos effect); from the second QP on, backtrack along the input
                # step until the merit decreases
                if it == 1:
                    (Xbar, merit), Ubar = rollout_merit(self, x, U, D, refs), U
                else:
                    found = backtrack(self, x, D, refs, Ubar, U, merit)
                    if found is None:  # no decrease along this step: stationary to rounding when the step is small
                        converged = step_norm <= np.sqrt(self.tol)
                        break
                    Xbar, Ubar, merit = found
            else:
                Xbar, Ubar = np.vstack([x[None], X[1:]]), U
            warm = sol.z
        times = {"linearize": t_lin, "assemble": t_asm, "solve": t_sol}
        plan = self._accept(x, D, box, *good) if good is not None else None
        if plan is None:
            plan = self._fallback(x, D, sol.status if sol is not None else "not solved", it, refs)
        elif self.iterations > 1:
            plan.violation = merit_of(self, plan.X, plan.U, D, refs)[1]
            plan.converged = converged and plan.violation <= np.sqrt(self.tol)
        plan.iterations = it
        plan.step_norm = step_norm
        plan.iteration_status = statuses
        plan.solver_iterations = sol.iterations if sol is not None else None
        plan.times = times
        plan.times["total"] = time.perf_counter() - t_start
        return self._keep(plan)

    def stage_data(self, x: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, D: np.ndarray) -> StageData:
        """The :class:`~ltvmpc.stages.StageData` of one iteration along ``Xbar (N+1, nx)``, ``Ubar (N, nu)``
        with disturbances ``D (N, nd)`` from ``x (nx,)``, by the controller's evaluation."""
        const = self._constant
        if const is not None:
            if self._constant_E is None:  # (shares the constant arrays and their flat vector)
                return StageData(x, const.A, const.B, const.c, const.C, const.D, const.d, flat=const.flat)
            E, F = self._constant_E
            d = const.d.copy()
            d[:self.N] -= D @ F.T
            if d.shape[0] > self.N:  # terminal rows: the last stage's disturbance held
                d[self.N] -= F @ D[-1]
            return StageData(x, const.A, const.B, const.c + np.einsum("kij,kj->ki", E, D), const.C, const.D, d)
        comp = self.compiled
        if comp is not None:
            return comp.stages(x, Xbar, Ubar, D if D.shape[1] else self.no_disturbance)
        return linearize_stages(self.model, x, Xbar, Ubar, D, self.qp.terminal_rows)

    def _build_qp(self, x: np.ndarray, Xbar: np.ndarray, Ubar: np.ndarray, D: np.ndarray,
                  refs: References) -> tuple[ConicQP, Any, tuple[np.ndarray, np.ndarray] | None, float]:
        """The QP of one iteration: ``(qp, condensed basis or None, stage-0 rows (Gu0, h0), t)`` with ``t``
        the time at which the linearisation ended (the rest is assembly); the stage-0 rows are
        ``Gu0 u <= h0`` at the measured state."""
        comp = self.compiled
        if comp is not None and self.condensed is not None and comp.condensed_compiled and self.qp.weights_as_built \
                and self.output_cost is None:
            out = comp.condensed(x, Xbar, Ubar, D if D.shape[1] else self.no_disturbance, refs.x)
            t1 = time.perf_counter()
            qp, basis = self.condensed.from_values(out[:-2], refs, comp.polygon)
            return qp, basis, (out[-2], out[-1]), t1
        data = self.stage_data(x, Xbar, Ubar, D)
        t1 = time.perf_counter()
        rows = self.qp.stage0_rows(data, x) if self.model.ng else None
        if self.condensed is None:
            qp = self.qp.assemble(data, refs)
            return qp if self.output_cost is None else self.output_cost.fold(qp, Xbar, Ubar, D), None, rows, t1
        terms = None if self.output_cost is None else self.output_cost.terms(Xbar, Ubar, D)
        qp, basis = self.condensed.build(data, refs, terms)
        return qp, basis, rows, t1

    def _accept(self, x: np.ndarray, D: np.ndarray, box: tuple[np.ndarray, np.ndarray], sol: QPSolution,
                qp: ConicQP, it: int, rows: tuple[np.ndarray, np.ndarray] | None,
                unpacked: tuple[np.ndarray, np.ndarray, np.ndarray]) -> Plan | None:
        X, U, S = unpacked
        u0 = self.checked_input(x, U[0], D[0], box, rows)
        if u0 is None or sol.z is None:
            return None
        if "objective" in sol.info:
            obj = sol.info["objective"]
        elif qp.structure is self.qp and qp.P is self.qp.P:  # the horizon QP's own P (dense when small): the same value, faster
            obj = self.qp.objective(sol.z, q=qp.q)
        else:
            obj = qp.objective(sol.z)
        return Plan(u=u0, X=X, U=U, status=sol.status, slack_max=float(S.max(initial=0.0)),
                    objective=obj, iterations=it)
