"""Peer benchmark: ltvmpc against qpmpc, TinyMPC and do-mpc on LTI problems that the tools can express.

``python -m solvers_bench peers --json bench-out/peers.json`` (the peers come with ``pip install
"ltvmpc[peers]"``; a peer that is not installed is reported as missing, not timed).

The problems
------------
Both are written ``min sum_{k=0}^{N-1} (x_k' Q x_k + u_k' R u_k) + x_N' P_T x_N`` subject to ``x_{k+1} = A
x_k + B u_k``, input bounds, hard state bounds on ``x_1 .. x_N`` and (UAM) hard rows ``C x_k + D u_k <= h``
on stages ``0 .. N-1``, at ``N`` = 7, 25 and 100.

* **cart-pole** (:func:`cartpole_problem`): the cart-pole of ``examples/cartpole.py`` linearised upright
  (explicit Euler, ``Ts = 0.02`` s), state ``[p, v, phi, w]``, input ``F``, ``Q = diag(10, 1, 50, 1)``,
  ``R = 1``, ``|F| <= 10``, ``|x| <= (1, 2, 0.4, 2)``. Every peer can express it.
* **UAM** (:func:`uam_problem`): the paper's wheeled aerial manipulator (:class:`~ltvmpc.uam.UAMPipeModel`)
  linearised at the origin with zero wind, state ``[theta, theta_dot]``, inputs ``[F, tau_1, tau_2]``, case
  2's weights, its input bounds, ``|theta| <= 30 deg`` and its seven path rows (the no-slip friction cones
  and the wheel-torque rows) linearised there, all hard; ``P_T`` the DARE weight, as ltvmpc's default.
  Two of its rows mix the state and the inputs (``98.1 theta + F + 86.6 tau_2 <= 169.9``): TinyMPC's
  linear constraints act on the state and the input separately (``Alin_x x <= b_x``, ``Alin_u u <=
  b_u``), so TinyMPC cannot express this problem and is not run on it.

Conversions (each tool solves exactly the same problem)
--------------------------------------------------------
* **Terminal weight (cart-pole).** TinyMPC cannot take a terminal weight: its ADMM applies the
  infinite-horizon Riccati solution ``P_inf`` of the rho-augmented weights ``(Q + rho I, R + rho I)`` at the
  last knot point, and its penalty adds ``rho/2 ||x_N||^2`` back, so the problem it solves has the terminal
  weight ``P_T = P_inf - rho I``. Every tool therefore gets ``P_T = P_inf - rho I`` (``rho`` = :data:`RHO`),
  computed by TinyMPC's own ``compute_cache_terms``; it is within a few per cent of the DARE weight.
* **TinyMPC** counts knot points: horizon ``N`` is ``N + 1`` knot points. It also bounds ``x_0``, which
  the replayed states always satisfy. TinyMPC 0.0.8's ``setup`` adds ``rho`` to ``Q`` and ``R`` twice when
  it computes its cache in C++ (``tiny_api.cpp``: ``work->Q = Q + rho I``, then
  ``tiny_precompute_and_set_cache`` adds ``rho I`` again, and stops its Riccati iteration at a change of
  1e-5), so it would solve a problem with stage weights ``Q + rho I``. The benchmark calls its Python
  ``compute_cache_terms()`` after ``setup``, which installs the cache of ``(Q + rho I, R + rho I)``; with
  it, and without active bounds, TinyMPC's input equals the reference's to 1e-8. It prints a line per
  solve, which the benchmark sends to ``/dev/null`` (at the file-descriptor level, for the whole run).
* **qpmpc** takes scalar weights ``w ||x||^2``. It gets the states ``x~ = S x`` with ``S = Q^(1/2)``
  (``A~ = S A S^-1``, ``B~ = S B``, bounds and rows scaled), stage weight 1 and input weight ``R`` (scalar:
  the UAM's ``R`` is scaled into the inputs the same way, ``u~ = R^(1/2) u``); its scalar terminal weight
  cannot hold ``S^-1 P_T S^-1``, so that term is added to its condensed QP after ``MPCQP`` builds it
  (Hessian once, gradient each step). Its rows act on ``x_0 .. x_{N-1}``; the bound on ``x_N`` is written
  at stage ``N - 1`` as ``[A; -A] x_{N-1} + [B; -B] u_{N-1} <= x_max``. It solves its condensed QP with
  DAQP through qpsolvers, the problem object reused between steps.
* **do-mpc** gets the discrete model ``x+ = A x + B u``, ``lterm = x'Qx + u'Ru``, ``mterm = x'P_T x``, no
  input-rate term, the rows as nonlinear constraints (hard), and IPOPT (tolerance 1e-10).
* **ltvmpc** gets a :class:`~ltvmpc.LinearModel` with hard state bounds, hard rows and ``P=P_T``.

The run
-------
Per problem, a seeded set of states (closed loops of the reference from several starts, some riding the
bounds) is replayed through every tool, each keeping its own warm start, interleaved in blocks of
:data:`BLOCK` states (each tool steps through a block in turn, in a rotating order; the first two steps of
each block are left out of the times). The reference is Clarabel with tolerances of 1e-13 on the same QP,
solved afresh at every state (:data:`REFERENCE_SETTINGS`). Per tool: median and p99 step time and the
largest first-input error against the reference.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ltvmpc import LTVMPC, LinearModel

#: TinyMPC's ADMM penalty (also sets the cart-pole's shared terminal weight, see the module docstring)
RHO = 10.0
HORIZONS = (7, 25, 100)
#: ltvmpc's configurations in the benchmark: a backend name (the sparse formulation), or "<backend>-condensed"
#: (the condensed formulation: with daqp and a LinearModel, the step of ltvmpc.condensed_step)
LTVMPC_BACKENDS = ("riccati", "daqp-condensed", "daqp", "piqp", "clarabel", "osqp")
PEERS = ("qpmpc", "tinympc", "do-mpc")
#: ltvmpc's first-input error allowed by the peer target (max abs, every state)
ACCURACY = 1e-6
#: states per block of the interleaved replay
BLOCK = 20
#: Clarabel for the reference: at 1e-10 its first input was 1.2e-6 from DAQP's on one N = 25 state (the
#: terminal weight's eigenvalues reach 9e4); at these settings the two agree to 1e-10
REFERENCE_SETTINGS = {"tol_gap_abs": 1e-13, "tol_gap_rel": 1e-13, "tol_feas": 1e-13, "tol_ktratio": 1e-10,
                      "max_iter": 500}


@dataclass
class PeerProblem:
    """One LTI benchmark problem (see the module docstring): weights ``Q (nx,)``, ``R (nu,)`` (diagonals),
    input bounds, hard state bounds on ``x_1 .. x_N`` (``inf``: none), hard rows ``C x_k + D u_k <= h`` on
    stages ``0 .. N-1`` (none: zero rows), terminal weight ``P``, and a draw of replay starts."""

    name: str
    title: str
    ts: float
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    u_lb: np.ndarray
    u_ub: np.ndarray
    x_lb: np.ndarray
    x_ub: np.ndarray
    P: np.ndarray
    start: Callable[[np.random.Generator], np.ndarray]
    C: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    D: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    h: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: why a peer cannot express this problem (it is then not run on it)
    not_expressible: dict = field(default_factory=dict)
    #: steps of each closed loop of the replay (:func:`replay_states`)
    loop_steps: int = 40

    @property
    def rows(self) -> bool:
        return self.h.size > 0

    def describe(self) -> dict:
        """The problem's data for the JSON."""
        d = {"title": self.title, "ts": self.ts, "A": self.A.tolist(), "B": self.B.tolist(), "Q": self.Q.tolist(),
             "R": self.R.tolist(), "u_lb": self.u_lb.tolist(), "u_ub": self.u_ub.tolist(),
             "x_lb": [None if not np.isfinite(v) else v for v in self.x_lb],
             "x_ub": [None if not np.isfinite(v) else v for v in self.x_ub], "P_T": self.P.tolist()}
        if self.rows:
            d.update(C=self.C.tolist(), D=self.D.tolist(), h=self.h.tolist())
        return d


def cartpole_lti(ts: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """``(A (4, 4), B (4, 1))``: the example cart-pole's Euler step linearised upright."""
    import sys
    from pathlib import Path
    examples = str(Path(__file__).resolve().parents[1] / "examples")
    if examples not in sys.path:
        sys.path.insert(0, examples)
    from cartpole import CartPole
    A, B, _ = CartPole(ts=ts).linearize(np.zeros(4), np.zeros(1), np.zeros(0))
    return A, B


def terminal_weight(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``P_T = P_inf - rho I`` from TinyMPC's own cache computation for weights ``Q (nx, nx)``, ``R (nu, nu)``
    (see the module docstring)."""
    import tinympc
    m = tinympc.TinyMPC()
    m.setup(A, B, Q, R, 8, rho=RHO)
    Pinf = np.asarray(m.compute_cache_terms()[1])
    return 0.5 * (Pinf + Pinf.T) - RHO * np.eye(A.shape[0])


def cartpole_problem() -> PeerProblem:
    """The LTI cart-pole (needs TinyMPC for the shared terminal weight)."""
    A, B = cartpole_lti()
    Q, R = np.array([10.0, 1.0, 50.0, 1.0]), np.array([1.0])
    x_max = np.array([1.0, 2.0, 0.4, 2.0])

    def start(rng: np.random.Generator) -> np.ndarray:
        x = rng.uniform(-0.6, 0.6, 4) * x_max
        if rng.random() < 0.5:  # towards the angle bound
            x[2], x[3] = 0.3 * np.sign(x[2] or 1.0), 0.4 * np.sign(x[2] or 1.0)
        return x
    return PeerProblem("cart-pole", "LTI cart-pole", 0.02, A, B, Q, R, np.array([-10.0]), np.array([10.0]),
                       -x_max, x_max, terminal_weight(A, B, np.diag(Q), np.diag(R)), start)


def uam_problem() -> PeerProblem:
    """The UAM of the paper linearised at the origin (zero wind), case 2's weights, every row hard."""
    from ltvmpc.uam import uam_controller, UAMPipeModel
    ref = uam_controller(2, solver="clarabel")  # (its terminal weight is the DARE at the origin: case 2's P)
    m = ref.model
    assert isinstance(m, UAMPipeModel)
    x0, u0, d0 = np.zeros(m.nx), np.zeros(m.nu), np.zeros(m.nd)
    A, B, _ = m.linearize(x0, u0, d0)
    g, Gx, Gu = m.constraint_jacobians(x0, u0, d0)
    Q, R = np.diag(ref.Q).copy(), np.diag(ref.R).copy()
    P = np.array(ref.P)

    def start(rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(-0.35, 0.35), rng.uniform(-0.6, 0.6)])
    return PeerProblem("uam", "UAM linearised at the origin", m.ts, A, B, Q, R, m.u_lb.copy(), m.u_ub.copy(),
                       m.x_lb.copy(), m.x_ub.copy(), P, start, C=np.array(Gx), D=np.array(Gu),
                       h=np.array(Gx @ x0 + Gu @ u0 - g),
                       not_expressible={"tinympc": "two rows mix the state and the inputs; TinyMPC 0.0.8's linear "
                                                   "constraints act on the state and the input separately"},
                       loop_steps=10)  # (the tilt settles within a few steps: short loops from many starts)


PROBLEMS: dict[str, Callable[[], PeerProblem]] = {"cart-pole": cartpole_problem, "uam": uam_problem}


def linear_model(prob: PeerProblem) -> LinearModel:
    kw: dict[str, Any] = {}
    if prob.rows:
        kw.update(C=prob.C, D=prob.D, h=prob.h, soft_constraints=[False] * prob.h.size)
    return LinearModel(prob.A, prob.B, prob.ts, prob.u_lb, prob.u_ub, x_lb=prob.x_lb, x_ub=prob.x_ub,
                       soft_state_bounds=False, **kw)


def controller(prob: PeerProblem, N: int, solver: Any) -> LTVMPC:
    """ltvmpc on a benchmark problem: hard state bounds and rows, terminal weight ``prob.P``, backend
    ``solver`` (a :class:`~ltvmpc.solvers.base.Backend`, a backend name, or ``"<name>-condensed"`` for the
    condensed formulation)."""
    formulation = "sparse"
    if isinstance(solver, str) and solver.endswith("-condensed"):
        solver, formulation = solver[:-len("-condensed")], "condensed"
    return LTVMPC(linear_model(prob), horizon=N, Q=prob.Q, R=prob.R, P=prob.P, solver=solver,
                  formulation=formulation)


class LTVMPCStep:
    """One ltvmpc controller as a peer tool: ``step(x) -> u``, keeping the last step's solver time (s)."""

    def __init__(self, prob: PeerProblem, N: int, solver: Any) -> None:
        self.ctrl = controller(prob, N, solver)
        self.solve_time = 0.0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        plan = self.ctrl.step(x)
        self.solve_time = plan.times["solve"]
        return plan.u


def reference_input(prob: PeerProblem, N: int) -> Callable:
    """The reference: Clarabel at :data:`REFERENCE_SETTINGS` on the same QP, a fresh start per state."""
    from ltvmpc.solvers import get_backend
    ctrl = controller(prob, N, get_backend("clarabel", **REFERENCE_SETTINGS))

    def solve(x: np.ndarray) -> np.ndarray:
        ctrl.reset()
        plan = ctrl.step(x)
        if plan.fallback:
            raise RuntimeError(f"reference failed at {x}: {plan.fallback}")
        return plan.u
    return solve


def tinympc_step(prob: PeerProblem, N: int) -> Callable:
    import tinympc
    if prob.rows:
        raise ValueError(f"TinyMPC cannot express {prob.title}: {prob.not_expressible.get('tinympc')}")
    m = tinympc.TinyMPC()
    m.setup(prob.A, prob.B, np.diag(prob.Q), np.diag(prob.R), N + 1, rho=RHO, x_min=prob.x_lb, x_max=prob.x_ub,
            u_min=prob.u_lb, u_max=prob.u_ub, abs_pri_tol=1e-6, abs_dua_tol=1e-6, max_iter=2000)
    m.compute_cache_terms()  # (the cache of (Q + rho I, R + rho I); see the module docstring)

    def step(x: np.ndarray) -> np.ndarray:
        m.set_x0(x)
        # a copy: TinyMPC's solution array is a view of its workspace, overwritten by the next solve
        return np.array(m.solve()["controls"], dtype=float)
    return step


def _finite_rows(M: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``lb <= M v <= ub`` as rows ``G v <= e``, leaving out infinite sides."""
    up, lo = np.isfinite(ub), np.isfinite(lb)
    return np.vstack([M[up], -M[lo]]), np.concatenate([ub[up], -lb[lo]])


def qpmpc_step(prob: PeerProblem, N: int) -> Callable:
    import qpmpc
    import qpsolvers
    from qpmpc.mpc_qp import MPCQP
    nx, nu = prob.B.shape
    s, r = np.sqrt(prob.Q), np.sqrt(prob.R)
    Si, Ri = np.diag(1.0 / s), np.diag(1.0 / r)
    # scaled coordinates x~ = S x, u~ = R^(1/2) u: unit weights
    At, Bt = np.diag(s) @ prob.A @ Si, np.diag(s) @ prob.B @ Ri
    Gx_b, ex = _finite_rows(Si, prob.x_lb, prob.x_ub)  # the state bounds, on x = S^-1 x~
    Gu_b, eu = _finite_rows(Ri, prob.u_lb, prob.u_ub)
    Cr = prob.C @ Si if prob.rows else np.zeros((0, nx))
    Dr = prob.D @ Ri if prob.rows else np.zeros((0, nu))
    C_list, D_list, e_list = [], [], []
    for k in range(N):
        rows_C = [Cr, np.zeros((Gu_b.shape[0], nx))]
        rows_D = [Dr, Gu_b]
        rows_e = [prob.h, eu]
        if k:  # state bounds on x_1 .. x_{N-1} (x_0 is given)
            rows_C.append(Gx_b)
            rows_D.append(np.zeros((Gx_b.shape[0], nu)))
            rows_e.append(ex)
        if k == N - 1:  # x_N = A x_{N-1} + B u_{N-1} within its bounds
            rows_C.append(Gx_b @ At)
            rows_D.append(Gx_b @ Bt)
            rows_e.append(ex)
        C_list.append(np.vstack(rows_C))
        D_list.append(np.vstack(rows_D))
        e_list.append(np.concatenate(rows_e))
    problem = qpmpc.MPCProblem(transition_state_matrix=At, transition_input_matrix=Bt, ineq_state_matrix=C_list,
                               ineq_input_matrix=D_list, ineq_vector=e_list, nb_timesteps=N,
                               terminal_cost_weight=None, stage_state_cost_weight=1.0,
                               stage_input_cost_weight=1.0, initial_state=np.zeros(nx),
                               target_states=np.zeros(N * nx))
    mpc_qp = MPCQP(problem)
    Pt = Si @ prob.P @ Si  # the terminal weight in qpmpc's coordinates
    mpc_qp.P = mpc_qp.P + mpc_qp.psi_last.T @ Pt @ mpc_qp.psi_last
    term = mpc_qp.psi_last.T @ Pt @ mpc_qp.phi_last  # gradient of the terminal term per unit x~_0

    def step(x: np.ndarray) -> np.ndarray:
        xt = s * x
        problem.update_initial_state(xt)
        mpc_qp.update_cost_vector(problem)
        mpc_qp.update_constraint_vector(problem)
        mpc_qp.q = mpc_qp.q + term @ xt
        U = qpsolvers.solve_problem(mpc_qp.problem, solver="daqp").x
        if U is None:
            return np.full(nu, np.nan)
        return np.asarray(U[:nu], float) / r
    return step


def dompc_step(prob: PeerProblem, N: int) -> Callable:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (do-mpc warns about optional features at import)
        import do_mpc
    import casadi as ca
    nx, nu = prob.B.shape
    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", shape=(nx, 1))
    u = model.set_variable("_u", "u", shape=(nu, 1))
    M = lambda a: ca.DM(np.atleast_2d(a))  # (CasADi products, not NumPy's on CasADi values)
    model.set_rhs("x", M(prob.A) @ x + M(prob.B) @ u)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = prob.ts
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10}
    Q, R = M(np.diag(prob.Q)), M(np.diag(prob.R))
    mpc.set_objective(lterm=x.T @ Q @ x + u.T @ R @ u, mterm=x.T @ M(prob.P) @ x)
    mpc.set_rterm(u=0.0)
    mpc.bounds["lower", "_x", "x"] = prob.x_lb
    mpc.bounds["upper", "_x", "x"] = prob.x_ub
    mpc.bounds["lower", "_u", "u"] = prob.u_lb
    mpc.bounds["upper", "_u", "u"] = prob.u_ub
    for i in range(prob.h.size):  # the rows, hard
        mpc.set_nl_cons(f"row{i}", M(prob.C[i:i + 1]) @ x + M(prob.D[i:i + 1]) @ u, ub=float(prob.h[i]))
    mpc.setup()
    first = [True]

    def step(x0: np.ndarray) -> np.ndarray:
        if first[0]:
            mpc.x0 = x0.reshape(-1, 1)
            mpc.set_initial_guess()
            first[0] = False
        return np.asarray(mpc.make_step(x0.reshape(-1, 1)), float).reshape(nu)
    return step


PEER_BUILDERS = {"qpmpc": qpmpc_step, "tinympc": tinympc_step, "do-mpc": dompc_step}
PEER_PACKAGES = {"qpmpc": "qpmpc", "tinympc": "tinympc", "do-mpc": "do_mpc"}


def installed(peer: str) -> bool:
    import importlib.util
    return importlib.util.find_spec(PEER_PACKAGES[peer]) is not None


def replay_states(prob: PeerProblem, count: int, seed: int = 0) -> np.ndarray:
    """``(count, nx)`` states: closed loops of the reference (N = 25) from seeded starts (``prob.start``),
    some on the bounds (the states a benchmark must include: where the constraints are active). A loop ends
    at a state where the reference finds no feasible input (such states are left out)."""
    rng = np.random.default_rng(seed)
    ref = reference_input(prob, 25)
    states: list[np.ndarray] = []
    while len(states) < count:
        x = prob.start(rng)
        for _ in range(prob.loop_steps):
            try:
                u = ref(x)
            except RuntimeError:  # (no input keeps this state within the hard bounds: a new start)
                break
            states.append(x.copy())
            x = prob.A @ x + prob.B @ u
            if len(states) >= count:
                break
    return np.array(states)


def run(horizons: tuple[int, ...] = HORIZONS, states: int = 200, backends: tuple[str, ...] = LTVMPC_BACKENDS,
        peers: tuple[str, ...] = PEERS, progress: bool = False, warmup: int = 2,
        problems: tuple[str, ...] = tuple(PROBLEMS)) -> dict:
    """The benchmark: ``{"problems": {name: {"problem", "states", "states_left_out", "not_expressible",
    "horizons": {N: {tool: {median_ms, p99_ms, max_error, ..., setup_s}}}, "warm_start_N7"}}, "missing",
    "targets"}`` (``setup_s``: the seconds to build that tool for the problem and horizon)
    (``warm_start_N7``: :func:`~solvers_bench.floor.warm_start_study` of riccati at N = 7 on the same
    states)."""
    missing = [p for p in peers if not installed(p)]
    out: dict[str, Any] = {"problems": {}, "missing": missing, "rho": RHO}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(problems) * len(horizons) * states, desc="peers", unit="state")
    for name in problems:
        prob = PROBLEMS[name]()
        X = replay_states(prob, states)
        # the reference at every horizon first; a state whose QP it cannot solve at some horizon (a state on
        # the edge of the feasible set, where the interior point reports infeasibility) is left out
        U_refs = {}
        for N in horizons:
            ref = reference_input(prob, N)
            U_refs[N] = np.array([_or_nan(ref, x, prob.B.shape[1]) for x in X])
        keep = np.all([np.isfinite(U).all(axis=1) for U in U_refs.values()], axis=0)
        X = X[keep]
        U_refs = {N: U[keep] for N, U in U_refs.items()}
        if bar is not None:  # (the states left out are not replayed)
            bar.total -= len(horizons) * (states - len(X))
            bar.refresh()
        run_peers = [p for p in peers if p not in missing and p not in prob.not_expressible]
        res: dict[str, Any] = {"problem": prob.describe(), "states": int(len(X)),
                               "states_left_out": int((~keep).sum()),
                               "not_expressible": {p: prob.not_expressible[p] for p in peers
                                                   if p in prob.not_expressible},
                               "horizons": {}}
        with quiet_stdout():
            for N in horizons:
                res["horizons"][str(N)] = _horizon(prob, N, X, U_refs[N], backends, run_peers, warmup, bar)
        if "riccati" in backends:  # the warm-start decision, measured on the same states (N = 7)
            from .floor import warm_start_study
            res["warm_start_N7"] = warm_start_study(controller(prob, 7, "riccati"), X)
        out["problems"][name] = res
    if bar is not None:
        bar.close()
    out["targets"] = targets(out)
    return out


class quiet_stdout:
    """File descriptor 1 sent to /dev/null (TinyMPC's C++ prints a line per solve); Python's own output
    keeps going to the original stdout."""

    def __enter__(self) -> None:
        import os
        import sys
        sys.stdout.flush()
        self._saved = os.dup(1)
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)
        self._py = sys.stdout
        sys.stdout = os.fdopen(os.dup(self._saved), "w")

    def __exit__(self, *exc: Any) -> None:
        import os
        import sys
        sys.stdout.flush()
        sys.stdout.close()
        sys.stdout = self._py
        os.dup2(self._saved, 1)
        os.close(self._saved)
        os.close(self._null)


def _or_nan(ref: Callable, x: np.ndarray, nu: int) -> np.ndarray:
    """The reference's input at ``x``, or NaN where it finds no feasible input."""
    try:
        return ref(x)
    except RuntimeError:
        return np.full(nu, np.nan)


def _horizon(prob: PeerProblem, N: int, X: np.ndarray, U_ref: np.ndarray, backends: tuple[str, ...],
             peers: list[str], warmup: int, bar: Any) -> dict:
    """One horizon of :func:`run`: every tool steps through ``X``, interleaved; ``U_ref (len(X), nu)`` the
    reference's inputs."""
    builders: dict[str, Callable] = {f"ltvmpc {b}": lambda b=b: LTVMPCStep(prob, N, b) for b in backends}
    builders.update({p: lambda p=p: PEER_BUILDERS[p](prob, N) for p in peers})
    tools: dict[str, Callable] = {}
    setup: dict[str, float] = {}  # seconds to build each tool for this problem and horizon
    for n, build in builders.items():
        t0 = time.perf_counter()
        tools[n] = build()
        setup[n] = time.perf_counter() - t0
    names = list(tools)
    times: dict[str, list[float]] = {n: [] for n in names}
    solves: dict[str, list[float]] = {n: [] for n in names}
    errs: dict[str, list[float]] = {n: [] for n in names}
    # interleaved in blocks of BLOCK states: each tool steps through a block in turn (rotating which goes
    # first), so that slow periods of the machine hit every tool alike while each runs with its own data in
    # cache (state by state, do-mpc's working set evicted ltvmpc's and doubled its step)
    for b0 in range(0, len(X), BLOCK):
        rot = (b0 // BLOCK) % len(names)
        for n in names[rot:] + names[:rot]:
            for i in range(b0, min(b0 + BLOCK, len(X))):
                t0 = time.perf_counter()
                u = tools[n](X[i])
                t1 = time.perf_counter()
                times[n].append(t1 - t0)
                if isinstance(tools[n], LTVMPCStep):
                    solves[n].append(tools[n].solve_time)
                errs[n].append(float(np.abs(u - U_ref[i]).max()) if np.isfinite(u).all() else float("inf"))
        if bar is not None:
            bar.update(min(BLOCK, len(X) - b0))
    res = {}
    keep = np.arange(len(X)) % BLOCK >= warmup  # (the first `warmup` steps of every block are cold: left out)
    for n in names:
        t = np.array(times[n])[keep] * 1e3
        e = np.array(errs[n])
        res[n] = {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
                  "max_error": float(e.max()), "errors_above_1e-3": int((e > 1e-3).sum()),
                  "errors_above_1e-6": int((e > 1e-6).sum()), "setup_s": setup[n]}
        if solves[n]:  # ltvmpc: the step's own work beyond the solver call (us, median over the replay)
            res[n]["step_minus_solve_us"] = float(np.median(t - np.array(solves[n])[keep] * 1e3) * 1e3)
    return res


def targets(res: dict) -> dict:
    """Per problem and horizon: ltvmpc's fastest step among the backends within :data:`ACCURACY` on every
    state, over the fastest peer's step (whatever its accuracy); goal <= 0.8. And the cart-pole's
    LinearModel step minus solve at N = 7 (riccati); goal <= 8 us."""
    out = {}
    for name, pr in res["problems"].items():
        for N, tools in pr["horizons"].items():
            key = f"peers {name} N={N}"
            ours = {n: r for n, r in tools.items() if n.startswith("ltvmpc ") and r["max_error"] <= ACCURACY}
            peers = {n: r for n, r in tools.items() if not n.startswith("ltvmpc ")}
            if not ours or not peers:
                out[key] = {"value": None, "goal": "<= 0.8", "met": False,
                            "note": "no accurate ltvmpc backend" if not ours else "no peer installed"}
                continue
            best = min(ours, key=lambda n: ours[n]["median_ms"])
            fastest = min(peers, key=lambda n: peers[n]["median_ms"])
            ratio = ours[best]["median_ms"] / peers[fastest]["median_ms"]
            out[key] = {"value": ratio, "goal": "<= 0.8", "met": bool(ratio <= 0.8),
                        "note": f"{best} {ours[best]['median_ms']:.3f} ms / {fastest} "
                                f"{peers[fastest]['median_ms']:.3f} ms"}
    seven = res["problems"].get("cart-pole", {}).get("horizons", {}).get("7", {})
    rest = seven.get("ltvmpc riccati", {}).get("step_minus_solve_us")
    if rest is not None:
        out["LinearModel N=7 step - solve (us)"] = {"value": rest, "goal": "<= 8", "met": bool(rest <= 8.0),
                                                    "note": "cart-pole, ltvmpc riccati, median over the replay"}
    return out


def peers_markdown(res: dict) -> str:
    """Per problem the peer table (one row per tool and horizon), then the targets, for the docs and the
    report."""
    lines: list[str] = []
    for name, pr in res["problems"].items():
        lines += [f"**{pr['problem']['title']}** ({pr['states']} states per horizon):", "",
                  "| N | tool | median step (ms) | p99 step (ms) | max first-input error | states off by > 1e-3 | "
                  "setup (s) |",
                  "|---|---|---|---|---|---|---|"]
        for N, tools in pr["horizons"].items():
            for n, r in sorted(tools.items(), key=lambda kv: kv[1]["median_ms"]):
                setup = f"{r['setup_s']:.3f}" if "setup_s" in r else "-"
                lines.append(f"| {N} | {n} | {r['median_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_error']:.1e} | "
                             f"{r['errors_above_1e-3']} of {pr['states']} | {setup} |")
        for peer, why in pr.get("not_expressible", {}).items():
            lines += ["", f"Not run on this problem: {peer} ({why})."]
        lines.append("")
        if pr.get("warm_start_N7"):
            from .floor import warm_start_markdown
            lines += [warm_start_markdown(pr["warm_start_N7"], f"{pr['problem']['title']}, N = 7, the same states")]
    lines += ["| target | value | goal | met | |", "|---|---|---|---|---|"]
    for name, t in res["targets"].items():
        v = "-" if t["value"] is None else f"{t['value']:.2f}"
        lines.append(f"| {name} | {v} | {t['goal']} | {'yes' if t['met'] else 'no'} | {t['note']} |")
    if res.get("missing"):
        lines += ["", f"Not installed (not timed): {', '.join(res['missing'])}."]
    return "\n".join(lines) + "\n"


def plot_peers(res: dict, path: Any) -> None:
    """Median step time against the largest first-input error, one row of panels per problem and one panel
    per horizon, one marker per tool (ltvmpc's backends filled, peers open); the dotted line is the accuracy
    the target asks of ltvmpc."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ltvmpc.plotting import save_figure
    probs = list(res["problems"])
    hs = list(res["problems"][probs[0]]["horizons"])
    fig, axes = plt.subplots(len(probs), len(hs), figsize=(4.2 * len(hs), 3.8 * len(probs)), squeeze=False)
    for row, name in zip(axes, probs):
        pr = res["problems"][name]
        for ax, N in zip(row, hs):
            for n, r in pr["horizons"][N].items():
                err = max(r["max_error"], 1e-12)  # (an exact answer still gets a place on the log axis)
                ours = n.startswith("ltvmpc ")
                ax.plot(r["median_ms"], err, "o", mfc=None if ours else "none", label=n)
                ax.annotate(n.replace("ltvmpc ", ""), (r["median_ms"], err), fontsize=7, xytext=(3, 3),
                            textcoords="offset points")
            ax.axhline(ACCURACY, color="tab:red", ls=":", lw=1)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("median step time (ms)")
            ax.set_ylabel("max first-input error vs reference")
            ax.set_title(f"{pr['problem']['title']}, N = {N}")
    fig.suptitle("Step time against accuracy (filled: ltvmpc backends; red dotted: 1e-6)")
    fig.tight_layout()
    save_figure(fig, path)
