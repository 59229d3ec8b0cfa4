"""Peer benchmark: ltvmpc against qpmpc, TinyMPC and do-mpc on one LTI problem that every tool can express.

``python -m solvers_bench peers --json bench-out/peers.json`` (the peers come with ``pip install
"ltvmpc[peers]"``; a peer that is not installed is reported as missing, not timed).

The problem
-----------
The cart-pole of ``examples/cartpole.py`` linearised upright (explicit Euler, ``Ts = 0.02`` s), state
``[p, v, phi, w]``, input ``F``:

    min  sum_{k=0}^{N-1} (x_k' Q x_k + u_k' R u_k) + x_N' P_T x_N
    s.t. x_{k+1} = A x_k + B u_k,  |u_k| <= 10,  |x_k| <= (1, 2, 0.4, 2) for k = 1..N (hard)

with ``Q = diag(10, 1, 50, 1)``, ``R = 1`` and ``N`` = 7, 25 and 100.

Conversions (each tool solves exactly this problem)
---------------------------------------------------
* **Terminal weight.** TinyMPC cannot take a terminal weight: its ADMM applies the infinite-horizon
  Riccati solution ``P_inf`` of the rho-augmented weights ``(Q + rho I, R + rho I)`` at the last knot
  point, and its penalty adds ``rho/2 ||x_N||^2`` back, so the problem it solves has the terminal weight
  ``P_T = P_inf - rho I``. Every tool therefore gets ``P_T = P_inf - rho I`` (``rho`` = :data:`RHO`),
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
  (``A~ = S A S^-1``, ``B~ = S B``, bounds scaled), stage weight 1 and input weight ``R``; its scalar
  terminal weight cannot hold ``S^-1 P_T S^-1``, so that term is added to its condensed QP after
  ``MPCQP`` builds it (Hessian once, gradient each step). Its rows act on ``x_0 .. x_{N-1}``; the bound on
  ``x_N`` is written at stage ``N - 1`` as ``[A; -A] x_{N-1} + [B; -B] u_{N-1} <= x_max``. It solves its
  condensed QP with DAQP through qpsolvers, the problem object reused between steps.
* **do-mpc** gets the discrete model ``x+ = A x + B u``, ``lterm = x'Qx + u'Ru``, ``mterm = x'P_T x``, no
  input-rate term, and IPOPT (tolerance 1e-10).
* **ltvmpc** gets a :class:`~ltvmpc.LinearModel` with hard state bounds and ``P=P_T``.

The run
-------
A seeded set of states (closed loops of the reference from several starts, some riding the pole-angle
bound) is replayed through every tool, each keeping its own warm start, interleaved in blocks of
:data:`BLOCK` states (each tool steps through a block in turn, in a rotating order; the first two steps of
each block are left out of the times). The reference is Clarabel with tolerances of 1e-13 on the same QP, solved
afresh at every state (:data:`REFERENCE_SETTINGS`). Per tool: median and p99 step time and the largest first-input error against the
reference.
"""

from __future__ import annotations

import time
import warnings
from typing import Any, Callable

import numpy as np

from ltvmpc import LTVMPC, LinearModel

#: TinyMPC's ADMM penalty (also sets the shared terminal weight, see the module docstring)
RHO = 10.0
TS = 0.02
Q = np.diag([10.0, 1.0, 50.0, 1.0])
R = np.array([[1.0]])
U_MAX = np.array([10.0])
X_MAX = np.array([1.0, 2.0, 0.4, 2.0])
HORIZONS = (7, 25, 100)
LTVMPC_BACKENDS = ("riccati", "daqp", "piqp", "clarabel", "osqp")
PEERS = ("qpmpc", "tinympc", "do-mpc")
#: ltvmpc's first-input error allowed by the peer target (max abs, every state)
ACCURACY = 1e-6
#: states per block of the interleaved replay
BLOCK = 20
#: Clarabel for the reference: at 1e-10 its first input was 1.2e-6 from DAQP's on one N = 25 state (the
#: terminal weight's eigenvalues reach 9e4); at these settings the two agree to 1e-10
REFERENCE_SETTINGS = {"tol_gap_abs": 1e-13, "tol_gap_rel": 1e-13, "tol_feas": 1e-13, "tol_ktratio": 1e-10,
                      "max_iter": 500}


def cartpole_lti() -> tuple[np.ndarray, np.ndarray]:
    """``(A (4, 4), B (4, 1))``: the example cart-pole's Euler step linearised upright."""
    import sys
    from pathlib import Path
    examples = str(Path(__file__).resolve().parents[1] / "examples")
    if examples not in sys.path:
        sys.path.insert(0, examples)
    from cartpole import CartPole
    A, B, _ = CartPole(ts=TS).linearize(np.zeros(4), np.zeros(1), np.zeros(0))
    return A, B


def terminal_weight(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``P_T = P_inf - rho I`` from TinyMPC's own cache computation (see the module docstring)."""
    import tinympc
    m = tinympc.TinyMPC()
    m.setup(A, B, Q, R, 8, rho=RHO)
    Pinf = np.asarray(m.compute_cache_terms()[1])
    return 0.5 * (Pinf + Pinf.T) - RHO * np.eye(A.shape[0])


def linear_model(A: np.ndarray, B: np.ndarray) -> LinearModel:
    return LinearModel(A, B, TS, -U_MAX, U_MAX, x_lb=-X_MAX, x_ub=X_MAX, soft_state_bounds=False,
                       state_names=["p", "v", "phi", "w"], input_names=["F"])


def controller(A: np.ndarray, B: np.ndarray, P: np.ndarray, N: int, solver: Any) -> LTVMPC:
    """ltvmpc on the benchmark's problem: hard state bounds, terminal weight ``P``, backend ``solver``."""
    return LTVMPC(linear_model(A, B), horizon=N, Q=np.diag(Q), R=np.diag(R), P=P, solver=solver)


class LTVMPCStep:
    """One ltvmpc controller as a peer tool: ``step(x) -> u``, keeping the last step's solver time (s)."""

    def __init__(self, A: np.ndarray, B: np.ndarray, P: np.ndarray, N: int, solver: Any) -> None:
        self.ctrl = controller(A, B, P, N, solver)
        self.solve_time = 0.0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        plan = self.ctrl.step(x)
        self.solve_time = plan.times["solve"]
        return plan.u


def reference_input(A: np.ndarray, B: np.ndarray, P: np.ndarray, N: int) -> Callable:
    """The reference: Clarabel at :data:`REFERENCE_SETTINGS` on the same QP, a fresh start per state."""
    from ltvmpc.solvers import get_backend
    ctrl = controller(A, B, P, N, get_backend("clarabel", **REFERENCE_SETTINGS))

    def solve(x: np.ndarray) -> np.ndarray:
        ctrl.reset()
        plan = ctrl.step(x)
        if plan.fallback:
            raise RuntimeError(f"reference failed at {x}: {plan.fallback}")
        return plan.u
    return solve


def tinympc_step(A: np.ndarray, B: np.ndarray, P: np.ndarray, N: int) -> Callable:
    import tinympc
    m = tinympc.TinyMPC()
    m.setup(A, B, Q, R, N + 1, rho=RHO, x_min=-X_MAX, x_max=X_MAX, u_min=-U_MAX, u_max=U_MAX,
            abs_pri_tol=1e-6, abs_dua_tol=1e-6, max_iter=2000)
    m.compute_cache_terms()  # (the cache of (Q + rho I, R + rho I); see the module docstring)

    def step(x: np.ndarray) -> np.ndarray:
        m.set_x0(x)
        # a copy: TinyMPC's solution array is a view of its workspace, overwritten by the next solve
        return np.array(m.solve()["controls"], dtype=float)
    return step


def qpmpc_step(A: np.ndarray, B: np.ndarray, P: np.ndarray, N: int) -> Callable:
    import qpmpc
    import qpsolvers
    from qpmpc.mpc_qp import MPCQP
    nx, nu = B.shape
    s = np.sqrt(np.diag(Q))
    S, Si = np.diag(s), np.diag(1.0 / s)
    At, Bt = S @ A @ Si, S @ B
    xt_max = s * X_MAX
    I = np.eye(nx)
    box_u = np.vstack([np.eye(nu), -np.eye(nu)])
    C_list, D_list, e_list = [], [], []
    for k in range(N):
        C = np.zeros((0, nx)) if k == 0 else np.vstack([I, -I])  # x_0 is given: no rows on it
        D = np.zeros((C.shape[0], nu)) if k else np.zeros((0, nu))
        e = np.zeros(0) if k == 0 else np.concatenate([xt_max, xt_max])
        if k == N - 1:  # x_N = A x_{N-1} + B u_{N-1} within its bounds
            C = np.vstack([C, At, -At])
            D = np.vstack([D, Bt, -Bt])
            e = np.concatenate([e, xt_max, xt_max])
        C_list.append(np.vstack([C, np.zeros((2 * nu, nx))]))
        D_list.append(np.vstack([D, box_u]))
        e_list.append(np.concatenate([e, U_MAX, U_MAX]))
    problem = qpmpc.MPCProblem(transition_state_matrix=At, transition_input_matrix=Bt, ineq_state_matrix=C_list,
                               ineq_input_matrix=D_list, ineq_vector=e_list, nb_timesteps=N,
                               terminal_cost_weight=None, stage_state_cost_weight=1.0,
                               stage_input_cost_weight=float(R[0, 0]), initial_state=np.zeros(nx),
                               target_states=np.zeros(N * nx))
    mpc_qp = MPCQP(problem)
    Pt = Si @ P @ Si  # the terminal weight in qpmpc's coordinates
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
        return np.asarray(U[:nu], float)
    return step


def dompc_step(A: np.ndarray, B: np.ndarray, P: np.ndarray, N: int) -> Callable:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (do-mpc warns about optional features at import)
        import do_mpc
    nx, nu = B.shape
    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", shape=(nx, 1))
    u = model.set_variable("_u", "u", shape=(nu, 1))
    model.set_rhs("x", A @ x + B @ u)
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = TS
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10}
    mpc.set_objective(lterm=x.T @ Q @ x + u.T @ R @ u, mterm=x.T @ P @ x)
    mpc.set_rterm(u=0.0)
    mpc.bounds["lower", "_x", "x"] = -X_MAX
    mpc.bounds["upper", "_x", "x"] = X_MAX
    mpc.bounds["lower", "_u", "u"] = -U_MAX
    mpc.bounds["upper", "_u", "u"] = U_MAX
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


def replay_states(A: np.ndarray, B: np.ndarray, P: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """``(count, 4)`` states: closed loops of the reference from seeded starts, some pushed onto the pole
    angle bound (the states a benchmark must include: where the constraints are active). A loop ends at a
    state where the reference finds no feasible input (such states are left out)."""
    rng = np.random.default_rng(seed)
    ref = reference_input(A, B, P, 25)
    states: list[np.ndarray] = []
    while len(states) < count:
        x = rng.uniform(-0.6, 0.6, 4) * X_MAX
        if rng.random() < 0.5:  # towards the angle bound
            x[2], x[3] = 0.3 * np.sign(x[2] or 1.0), 0.4 * np.sign(x[2] or 1.0)
        for _ in range(40):
            try:
                u = ref(x)
            except RuntimeError:  # (no input keeps this state within the hard bounds: a new start)
                break
            states.append(x.copy())
            x = A @ x + B @ u
            if len(states) >= count:
                break
    return np.array(states)


def run(horizons: tuple[int, ...] = HORIZONS, states: int = 200, backends: tuple[str, ...] = LTVMPC_BACKENDS,
        peers: tuple[str, ...] = PEERS, progress: bool = False, warmup: int = 2) -> dict:
    """The benchmark: ``{"problem", "horizons": {N: {tool: {median_ms, p99_ms, max_error, ...}}}, "missing"}``."""
    A, B = cartpole_lti()
    P = terminal_weight(A, B)
    X = replay_states(A, B, P, states)
    # the reference at every horizon first; a state whose QP it cannot solve at some horizon (a state on
    # the edge of the feasible set, where the interior point reports infeasibility) is left out
    U_refs = {}
    for N in horizons:
        ref = reference_input(A, B, P, N)
        U_refs[N] = np.array([_or_nan(ref, x, B.shape[1]) for x in X])
    keep = np.all([np.isfinite(U).all(axis=1) for U in U_refs.values()], axis=0)
    X = X[keep]
    U_refs = {N: U[keep] for N, U in U_refs.items()}
    missing = [p for p in peers if not installed(p)]
    out: dict[str, Any] = {"problem": {"ts": TS, "Q": np.diag(Q).tolist(), "R": np.diag(R).tolist(),
                                       "u_max": U_MAX.tolist(), "x_max": X_MAX.tolist(), "rho": RHO,
                                       "P_T": P.tolist(), "states": int(len(X)),
                                       "states_left_out": int((~keep).sum())},
                           "missing": missing, "horizons": {}}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(horizons) * len(X), desc="peers", unit="state")
    with quiet_stdout():
        for N in horizons:
            out["horizons"][str(N)] = _horizon(A, B, P, N, X, U_refs[N], backends,
                                               [p for p in peers if p not in missing], warmup, bar)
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


def _horizon(A: np.ndarray, B: np.ndarray, P: np.ndarray, N: int, X: np.ndarray, U_ref: np.ndarray,
             backends: tuple[str, ...], peers: list[str], warmup: int, bar: Any) -> dict:
    """One horizon of :func:`run`: every tool steps through ``X``, interleaved; ``U_ref (len(X), nu)`` the
    reference's inputs."""
    tools: dict[str, Callable] = {f"ltvmpc {b}": LTVMPCStep(A, B, P, N, b) for b in backends}
    for p in peers:
        tools[p] = PEER_BUILDERS[p](A, B, P, N)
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
                  "errors_above_1e-6": int((e > 1e-6).sum())}
        if solves[n]:  # ltvmpc: the step's own work beyond the solver call (us, median over the replay)
            res[n]["step_minus_solve_us"] = float(np.median(t - np.array(solves[n])[keep] * 1e3) * 1e3)
    return res


def targets(res: dict) -> dict:
    """Per horizon: ltvmpc's fastest step among the backends within :data:`ACCURACY` on every state, over
    the fastest peer's step (whatever its accuracy); goal <= 0.8."""
    out = {}
    for N, tools in res["horizons"].items():
        ours = {n: r for n, r in tools.items() if n.startswith("ltvmpc ") and r["max_error"] <= ACCURACY}
        peers = {n: r for n, r in tools.items() if not n.startswith("ltvmpc ")}
        if not ours or not peers:
            out[f"peers N={N}"] = {"value": None, "goal": "<= 0.8", "met": False,
                                   "note": "no accurate ltvmpc backend" if not ours else "no peer installed"}
            continue
        best = min(ours, key=lambda n: ours[n]["median_ms"])
        fastest = min(peers, key=lambda n: peers[n]["median_ms"])
        ratio = ours[best]["median_ms"] / peers[fastest]["median_ms"]
        out[f"peers N={N}"] = {"value": ratio, "goal": "<= 0.8", "met": bool(ratio <= 0.8),
                               "note": f"{best} {ours[best]['median_ms']:.3f} ms / {fastest} "
                                       f"{peers[fastest]['median_ms']:.3f} ms"}
    seven = res["horizons"].get("7", {})
    fast = [r["step_minus_solve_us"] for n, r in seven.items() if "step_minus_solve_us" in r and n == "ltvmpc riccati"]
    if fast:
        out["LinearModel N=7 step - solve (us)"] = {"value": fast[0], "goal": "<= 8", "met": bool(fast[0] <= 8.0),
                                                    "note": "ltvmpc riccati, median over the replay"}
    return out


def peers_markdown(res: dict) -> str:
    """The peer table (one row per tool and horizon) and the targets, for the docs and the report."""
    lines = ["| N | tool | median step (ms) | p99 step (ms) | max first-input error | states off by > 1e-3 |",
             "|---|---|---|---|---|---|"]
    for N, tools in res["horizons"].items():
        for n, r in sorted(tools.items(), key=lambda kv: kv[1]["median_ms"]):
            lines.append(f"| {N} | {n} | {r['median_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_error']:.1e} | "
                         f"{r['errors_above_1e-3']} of {res['problem']['states']} |")
    lines += ["", "| target | value | goal | met | |", "|---|---|---|---|---|"]
    for name, t in res["targets"].items():
        v = "-" if t["value"] is None else f"{t['value']:.2f}"
        lines.append(f"| {name} | {v} | {t['goal']} | {'yes' if t['met'] else 'no'} | {t['note']} |")
    if res.get("missing"):
        lines += ["", f"Not installed (not timed): {', '.join(res['missing'])}."]
    return "\n".join(lines) + "\n"


def plot_peers(res: dict, path: Any) -> None:
    """Median step time against the largest first-input error, one panel per horizon, one marker per tool
    (ltvmpc's backends filled, peers open); the dotted line is the accuracy the target asks of ltvmpc."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ltvmpc.plotting import save_figure
    hs = list(res["horizons"])
    fig, axes = plt.subplots(1, len(hs), figsize=(4.2 * len(hs), 3.8), squeeze=False)
    for ax, N in zip(axes[0], hs):
        for n, r in res["horizons"][N].items():
            err = max(r["max_error"], 1e-12)  # (an exact answer still gets a place on the log axis)
            ours = n.startswith("ltvmpc ")
            ax.plot(r["median_ms"], err, "o", mfc=None if ours else "none", label=n)
            ax.annotate(n.replace("ltvmpc ", ""), (r["median_ms"], err), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        ax.axhline(ACCURACY, color="tab:red", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("median step time (ms)")
        ax.set_ylabel("max first-input error vs reference (N)")
        ax.set_title(f"N = {N}")
    fig.suptitle("LTI cart-pole: step time against accuracy (filled: ltvmpc backends; red: 1e-6)")
    fig.tight_layout()
    save_figure(fig, path)
