"""Export as C (issue 34): the folder builds under strict C99 and replays the Python controller's inputs;
the exported step run through ctypes matches the Python riccati controller in closed loops."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ltvmpc import LTVMPC, ConfigurationError, LinearModel, Model
from ltvmpc.native import c_compiler

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
sys.path.insert(0, str(EXAMPLES))

needs_cc = pytest.mark.skipif(c_compiler() is None, reason="needs a C compiler")
needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")


class Pendulum(Model):
    """A model written in the test: a damped pendulum with a torque input, a hard row on the torque plus
    the speed, and a disturbance torque."""

    def __init__(self) -> None:
        super().__init__(nx=2, nu=1, nd=1, ts=0.05, u_lb=[-2.0], u_ub=[2.0], x_lb=[-1.0, -np.inf],
                         x_ub=[1.0, np.inf], constraint_names=["torque"], soft_constraints=[False])

    def f(self, x, u, d):
        return np.array(self.f_symbolic(x, u, d, np), dtype=float)

    def f_symbolic(self, x, u, d, ops):
        return [x[1], 9.81 * ops.sin(x[0]) - 0.1 * x[1] + u[0] + d[0]]

    def constraints(self, x, u, d):
        return np.array(self.constraints_symbolic(x, u, d, np), dtype=float)

    def constraints_symbolic(self, x, u, d, ops):
        return [u[0] + 0.2 * x[1] - 1.9]


def cartpole(**kw) -> LTVMPC:
    from cartpole import CartPole
    return LTVMPC(CartPole(), 20, Q=[10.0, 1.0, 10.0, 1.0], R=[0.1], beta=1.0, solver="riccati",
                  evaluation="jit", **kw)


def linear() -> LTVMPC:
    import linear_model
    return linear_model.make_controller(solver="riccati")


def make(folder: Path, *targets: str) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-C", str(folder), *targets], capture_output=True, text=True, timeout=300)


@needs_cc
@needs_make
@pytest.mark.parametrize("factory", [cartpole, linear], ids=["cartpole", "linear"])
def test_folder_builds_strict_and_replays_python(tmp_path, factory):
    ctrl = factory()
    folder = ctrl_folder = tmp_path / "out"
    assert ctrl.export_c(folder, name="ctl") == folder  # (LTVMPC.export_c: ltvmpc.export.export_c)
    names = {p.name for p in ctrl_folder.iterdir()}
    assert {"ctl.h", "ctl.c", "ctl_solver.c", "ctl_data.c", "Makefile", "README.md", "test_ctl.c"} <= names
    r = make(folder)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (folder / "libctl.a").is_file()
    r = make(folder, "test")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "40 steps" in r.stdout
    text = (folder / "ctl.c").read_text() + (folder / "ctl_solver.c").read_text()
    assert "malloc" not in text and "printf" not in text and "clock_gettime" not in text


@needs_cc
@needs_make
def test_make_test_fails_on_a_wrong_vector(tmp_path):
    """The replay is a real check: one recorded input changed makes `make test` exit non-zero."""
    from ltvmpc.export import export_c
    folder = export_c(linear(), tmp_path / "out", name="ctl", test_steps=5)
    vec = folder / "ctl_vectors.c"
    text = vec.read_text()
    head, tail = text.split("ctl_tv_u[", 1)
    size, rest = tail.split("{\n    ", 1)
    first, others = rest.split(",", 1) if "," in rest.split("\n")[0] else rest.split("\n", 1)
    vec.write_text(head + "ctl_tv_u[" + size + "{\n    " + repr(float(first) + 1e-3) + "," + others)
    r = make(folder, "test")
    assert r.returncode != 0
    assert "steps, largest" in r.stdout  # (it built and ran: the mismatch, not a build error, failed it)


def test_refuses_what_it_cannot_export(tmp_path):
    from ltvmpc.export import export_c
    from cartpole import CartPole

    class NumericOnly(Model):
        def __init__(self) -> None:
            super().__init__(nx=1, nu=1, nd=0, ts=0.1, u_lb=[-1.0], u_ub=[1.0])

        def f(self, x, u, d):
            return np.array([-x[0] + u[0]])

    cases = [
        (LTVMPC(CartPole(), 5, solver="clarabel"), "solver='clarabel'"),
        (LTVMPC(CartPole(), 5, solver="riccati", evaluation="jit", iterations=2), "iterations=2"),
        (LTVMPC(NumericOnly(), 5, solver="riccati"), "only a numeric f"),
        (LTVMPC(CartPole(), 5, solver="riccati", evaluation="numpy"), "evaluation='numpy'"),
        (LTVMPC(CartPole(), 5, solver="riccati", evaluation="jit", time_limit=0.01), "time_limit"),
    ]
    for ctrl, words in cases:
        with pytest.raises(ConfigurationError, match=words.replace("(", r"\(")):
            export_c(ctrl, tmp_path / "never")
    assert not (tmp_path / "never").exists()
    good = linear()
    with pytest.raises(ConfigurationError, match="C identifier"):
        export_c(good, tmp_path / "never", name="1bad")
    with pytest.raises(ConfigurationError, match="precision"):
        export_c(good, tmp_path / "never", precision="half")


# ---------------------------------------------------------------- the C step in closed loop (ctypes)
PARITY = 1e-9  # largest |u_C - u_Python| over a closed loop, double precision (issue 34)
# the least-violating input: the same QP, whose slack curvature (1e-9) next to the inputs' unit one conditions it
# as 1e9, solved by DAQP in Python and by the C dual active set
LEAST_VIOLATING = 1e-6


def exported(ctrl, tmp_path, name="ctl", precision="double"):
    from ltvmpc import ExportedController
    from ltvmpc.export import export_c
    folder = export_c(ctrl, tmp_path / name, name=name, precision=precision, test_steps=5)
    return ExportedController(folder, model=ctrl.model)


def closed_loop_gap(ctrl, exp, x0, steps, d=None, x_ref=None, u_ref=None, plant=None):
    """max |u_C - u_Python| with both controllers stepped from the same states (the Python inputs applied to
    ``plant``, default the model's own step), and the Python plans' fallback count."""
    m = ctrl.model
    step = plant or (lambda x, u, k: m.step(x, u, np.zeros(m.nd) if d is None else np.asarray(d(k))[0]))
    ctrl.reset()
    exp.reset()
    x = np.asarray(x0, float)
    worst, fallbacks = 0.0, 0
    for k in range(steps):
        D = None if d is None else d(k)
        xr = None if x_ref is None else x_ref(k)
        ur = None if u_ref is None else u_ref(k)
        p = ctrl.step(x, D, x_ref=xr, u_ref=ur)
        q = exp.step(x, D, x_ref=xr, u_ref=ur)
        worst = max(worst, float(np.max(np.abs(p.u - q.u))))
        fallbacks += bool(p.fallback)
        assert bool(p.fallback) == bool(q.fallback), k
        x = step(x, p.u, k)
    return worst, fallbacks


@needs_cc
def test_exported_controller_protocol_and_errors(tmp_path):
    from ltvmpc import ExportedController, Plan
    ctrl = linear()
    exp = exported(ctrl, tmp_path)
    assert exp.horizon == ctrl.N and exp.model is ctrl.model
    plan = exp.step(np.zeros(ctrl.model.nx))
    assert isinstance(plan, Plan) and plan.u.shape == (ctrl.model.nu,) and plan.X.shape == (ctrl.N + 1, ctrl.model.nx)
    from ltvmpc import NonFiniteError, ShapeError
    with pytest.raises(ShapeError, match="state x"):
        exp.step(np.zeros(ctrl.model.nx + 1))
    with pytest.raises(NonFiniteError):
        exp.step(np.full(ctrl.model.nx, np.nan))
    with pytest.raises(ConfigurationError, match="not an ltvmpc export"):
        ExportedController(tmp_path / "nothing")
    (tmp_path / "ctl" / "ctl_data.c").write_text("this is not C\n")  # a build failure: an error, no fallback
    with pytest.raises(ConfigurationError, match="compiling ctl_data.c failed"):
        ExportedController(tmp_path / "ctl")


@needs_cc
def test_parity_cartpole_closed_loop(tmp_path):
    ctrl = cartpole()
    exp = exported(ctrl, tmp_path)
    ref = lambda k: np.array([0.4 if k >= 30 else 0.0, 0.0, 0.0, 0.0])
    worst, _ = closed_loop_gap(ctrl, exp, [0.0, 0.0, 0.25, 0.0], 60, x_ref=ref)
    assert worst <= PARITY


@needs_cc
def test_parity_quadrotor_closed_loop(tmp_path):
    import quadrotor
    ctrl = quadrotor.make_controller(solver="riccati", evaluation="jit")
    exp = exported(ctrl, tmp_path)
    x_op, u_op = ctrl.operating_point[:2]
    target = np.array([1.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    worst, _ = closed_loop_gap(ctrl, exp, np.zeros(6), 40, x_ref=lambda k: target, u_ref=lambda k: u_op)
    assert worst <= PARITY


@needs_cc
def test_parity_linear_model_closed_loop(tmp_path):
    import linear_model
    ctrl = linear()
    exp = exported(ctrl, tmp_path)
    worst, _ = closed_loop_gap(ctrl, exp, [0.5, 0.0, -0.3, 0.0], 60,
                               x_ref=lambda k: np.array([0.0, 0.0, linear_model.square_wave(k * ctrl.model.ts), 0.0]))
    assert worst <= PARITY


@needs_cc
def test_parity_user_model_with_disturbance_and_fallbacks(tmp_path):
    """A model written here, with a disturbance forecast, a hard row that binds and starts the loop far out
    (the fallback and the projection are exercised when they occur; the inputs must agree either way)."""
    ctrl = LTVMPC(Pendulum(), 15, Q=[10.0, 1.0], R=[0.1], solver="riccati", evaluation="jit")
    exp = exported(ctrl, tmp_path)
    d = lambda k: 0.3 * np.sin(0.2 * (k + np.arange(15)))[:, None]
    worst, _ = closed_loop_gap(ctrl, exp, [0.6, -1.0], 60, d=d)
    assert worst <= PARITY


def _uam_gap(tmp_path, duration):
    from ltvmpc.uam import run_uam, uam_controller, uam_scenario
    ctrl = uam_controller(2, solver="riccati", evaluation="jit")
    exp = exported(ctrl, tmp_path, name="uam")
    res = run_uam(ctrl, uam_scenario(2, duration=duration), shadow=exp)
    assert res.u_shadow is not None and np.isfinite(res.u_shadow).all()
    return float(np.max(np.abs(res.u - res.u_shadow))), res


@needs_cc
def test_parity_uam_case2_short(tmp_path):
    worst, _ = _uam_gap(tmp_path, 1.0)  # 50 closed-loop steps of case 2 (wind, mass error, noise)
    assert worst <= PARITY


@needs_cc
@pytest.mark.slow
def test_parity_uam_case2_300_steps(tmp_path):
    worst, _ = _uam_gap(tmp_path, 6.0)  # the target: 300 closed-loop states
    assert worst <= PARITY


@needs_cc
def test_parity_through_the_fallback(tmp_path):
    """Solves cut short (max_iter=2) send steps through the general path: the other starts, and where they
    do not converge the safe fallback (the LQR law first, then the shifted plan, projected onto the box and
    the hard row, the plan rolled out on the model); the C inputs must agree with Python's on every step."""
    ctrl = LTVMPC(Pendulum(), 15, Q=[10.0, 1.0], R=[0.1], solver="riccati", evaluation="jit",
                  solver_options={"max_iter": 2})
    exp = exported(ctrl, tmp_path)
    d = lambda k: 0.3 * np.sin(0.2 * (k + np.arange(15)))[:, None]
    worst, fallbacks = closed_loop_gap(ctrl, exp, [0.3, -0.5], 30, d=d)
    assert worst <= PARITY
    # from here the fallback's candidate (the LQR law at the torque bound) violates the hard row
    # u + 0.2 omega <= 1.9: each step projects it onto that row (Python: DAQP; C: its own dual active set)
    worst, fallbacks = closed_loop_gap(ctrl, exp, [-0.5, 1.0], 30)
    assert worst <= PARITY


@needs_cc
def test_left_out_references_mean_what_they_mean_in_python(tmp_path):
    """x_ref=None, u_ref=None (the C step's NULL) are zero in the C step as in the Python controller, on a
    model whose operating point is not zero (where 'held at the operating point' would differ); with the
    operating point passed explicitly (the header's NAME_x_op, NAME_u_op) both track it alike."""
    x_op, u_op = np.array([0.15, 0.0]), np.array([-9.81 * np.sin(0.15)])
    ctrl = LTVMPC(Pendulum(), 15, Q=[10.0, 1.0], R=[0.1], solver="riccati", evaluation="jit",
                  operating_point=(x_op, u_op, np.zeros(1)))
    exp = exported(ctrl, tmp_path)
    worst, _ = closed_loop_gap(ctrl, exp, [0.1, 0.05], 40)  # (every reference None: NULL in C)
    assert worst <= PARITY
    ctrl.reset()
    held = ctrl.step(np.array([0.1, 0.05]), x_ref=x_op, u_ref=u_op)
    ctrl.reset()
    zero = ctrl.step(np.array([0.1, 0.05]))
    assert np.max(np.abs(held.u - zero.u)) > 1e-3  # (the test tells the two meanings apart)
    worst, _ = closed_loop_gap(ctrl, exp, [0.1, 0.05], 40, x_ref=lambda k: x_op, u_ref=lambda k: u_op)
    assert worst <= PARITY
    header = (tmp_path / "ctl" / "ctl.h").read_text()
    assert "extern const ctl_real ctl_x_op[CTL_NX];" in header and "NULL: zeros" in header


class TwoInputs(Model):
    """Two inputs in a box and two hard rows: u1 + u2 <= 1 - x2, which no input in the box meets once
    x2 > 3, and u2 - u1 <= -0.375 x2. There the least-violating input (u2 at its bound, u1 anywhere in a
    range of equal total violation, nearest the candidate) is not the candidate clipped onto the box."""

    def __init__(self) -> None:
        super().__init__(nx=2, nu=2, nd=0, ts=0.05, u_lb=[-1.0, -1.0], u_ub=[1.0, 1.0],
                         constraint_names=["sum", "difference"], soft_constraints=[False, False])

    def f(self, x, u, d):
        return np.array(self.f_symbolic(x, u, d, np), dtype=float)

    def f_symbolic(self, x, u, d, ops):
        return [x[1], u[0] + u[1] - 0.5 * x[1]]

    def constraints(self, x, u, d):
        return np.array(self.constraints_symbolic(x, u, d, np), dtype=float)

    def constraints_symbolic(self, x, u, d, ops):
        return [u[0] + u[1] + x[1] - 1.0, u[1] - u[0] + 0.375 * x[1]]


@needs_cc
def test_parity_of_the_least_violating_fallback(tmp_path):
    """Where no input meets the hard rows, the C fallback returns Python's least-violating input (the same
    penalised QP, ltvmpc.safety), not the candidate clipped onto the box."""
    from ltvmpc.safety import safe_input
    ctrl = LTVMPC(TwoInputs(), 10, Q=[1.0, 1.0], R=[1.0, 1.0], solver="riccati", evaluation="jit")
    exp = exported(ctrl, tmp_path)
    x, ur = np.array([0.0, 4.0]), np.array([0.8, 0.3])
    p, q = ctrl.step(x, x_ref=x, u_ref=ur), exp.step(x, x_ref=x, u_ref=ur)
    assert "least-violating" in p.fallback and "least-violating" in q.fallback
    # (the first step's fallback is the LQR law around the references: here u_ref itself)
    Gu = ctrl.model.constraint_jacobians(x, ur, np.zeros(0))[2]
    u_lv, feasible = safe_input(ur, ctrl.model.u_lb, ctrl.model.u_ub, Gu, Gu @ ur - ctrl.model.constraints(x, ur, ()))
    assert not feasible and np.max(np.abs(u_lv - p.u)) <= 1e-12
    assert np.max(np.abs(u_lv - [0.5, -1.0])) <= 1e-6  # (u1 nearest 0.8 where the violation is least)
    assert np.max(np.abs(p.u - q.u)) <= LEAST_VIOLATING
    # (the shifted plan's fallback too, then solved steps once the rows can be met again)
    worst, fallbacks = closed_loop_gap(ctrl, exp, x, 30, x_ref=lambda k: x, u_ref=lambda k: ur)
    assert fallbacks >= 2 and worst <= LEAST_VIOLATING
    single = exported(ctrl, tmp_path, name="ctlf", precision="float")  # (its own slack curvature, 1e-3)
    ctrl.reset()
    p, q = ctrl.step(x, x_ref=x, u_ref=ur), single.step(x, x_ref=x, u_ref=ur)
    assert "least-violating" in q.fallback and np.max(np.abs(p.u - q.u)) <= FLOAT_AGREEMENT


# ---------------------------------------------------------------- ltvmpc export
FACTORY = '''
import sys
sys.path.insert(0, {examples!r})
import linear_model

def riccati():
    return linear_model.make_controller(solver="riccati")

def daqp():
    return linear_model.make_controller(solver="daqp")

def not_a_controller():
    return 42
'''


def test_cli_export_factory_and_errors(tmp_path, capsys):
    from ltvmpc.cli import main
    fac = tmp_path / "fac.py"
    fac.write_text(FACTORY.format(examples=str(EXAMPLES)))
    out = tmp_path / "out"
    assert main(["export", "--factory", f"{fac}:riccati", "--out", str(out), "--name", "lin",
                 "--precision", "float"]) == 0
    assert (out / "lin.h").is_file() and "typedef float lin_real;" in (out / "lin.h").read_text()
    assert main(["export", "--factory", f"{fac}:daqp", "--out", str(tmp_path / "x")]) == 2
    assert "solver='daqp'" in capsys.readouterr().err
    assert main(["export", "--factory", f"{fac}:not_a_controller", "--out", str(tmp_path / "x")]) == 2
    assert "not an LTVMPC" in capsys.readouterr().err
    assert main(["export", "--factory", "no_such_module_xyz:f", "--out", str(tmp_path / "x")]) == 2
    assert "cannot import" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    with pytest.raises(SystemExit):
        main(["export", "--out", str(tmp_path / "x")])  # neither --case nor --factory


@needs_cc
@needs_make
def test_cli_export_uam_case_builds(tmp_path):
    from ltvmpc.cli import main
    assert main(["export", "--case", "2", "--out", str(tmp_path / "uam"), "--name", "uam"]) == 0
    r = make(tmp_path / "uam", "test")
    assert r.returncode == 0, r.stdout + r.stderr


# ---------------------------------------------------------------- single precision
FLOAT_AGREEMENT = 1e-3  # float build against the double build on the same states, relative to 1 + |u|


@needs_cc
def test_float_uam_case2_stabilises_without_hard_violation(tmp_path):
    from ltvmpc.uam import run_uam, uam_controller, uam_scenario
    ctrl = uam_controller(2, solver="riccati", evaluation="jit")
    single = exported(ctrl, tmp_path, name="uamf", precision="float")
    double = exported(ctrl, tmp_path, name="uamd")
    res = run_uam(single, uam_scenario(2, duration=6.0), shadow=double)
    s = res.summary()
    assert s["stabilised"] and s["solver_failures"] == 0
    assert s["max_margin_violation"] <= 0.0  # the plant's contact margins (the hard rows) all held
    m = ctrl.model
    assert np.all(res.u >= m.u_lb) and np.all(res.u <= m.u_ub)
    rel = np.abs(res.u - res.u_shadow) / (1.0 + np.abs(res.u_shadow))
    assert float(rel.max()) <= FLOAT_AGREEMENT


@needs_cc
def test_float_cartpole_stabilises_without_hard_violation(tmp_path):
    ctrl = cartpole()
    single = exported(ctrl, tmp_path, name="cpf", precision="float")
    m = ctrl.model
    x = np.array([0.0, 0.0, 0.25, 0.0])
    worst_row = -np.inf
    for k in range(150):
        p = single.step(x)
        assert np.all(p.u >= m.u_lb) and np.all(p.u <= m.u_ub)
        worst_row = max(worst_row, float(np.max(m.constraints(x, p.u, np.zeros(0)))))
        x = m.step(x, p.u, np.zeros(0))
    assert abs(x[2]) < 0.01 and abs(x[0]) < 0.05  # upright, near the origin after 3 s
    # the hard motor rows held on the plant, to float's resolution (a few 1e-7 N on rows of 10 N). (A float
    # solve of this N = 20 horizon can still stop with a factorisation failure and take the fallback: the
    # count and the inputs against the double build's are measured by python -m solvers_bench embedded.)
    assert worst_row <= 1e-6
    # the float build refines every Newton direction (double only beyond barrier weights of 1e8), with up to
    # 8 steps: the cause of most of its factorisation failures (ltvmpc/export/precision.py)
    solver = (tmp_path / "cpf" / "cpf_solver.c").read_text()
    assert "REFINE_W = 0.0f," in solver and "REFINE_W = 1e8" not in solver
    opts = (tmp_path / "cpf" / "cpf_data.c").read_text().split("cpf_opts")[1]
    assert opts.count(", 8.0f,") == 3  # (refine, in each start's opts)


@needs_cc
@needs_make
def test_the_deploy_page_runs_as_written(tmp_path, monkeypatch):
    root = Path(__file__).resolve().parent.parent
    sys.path.insert(0, str(root / "docs"))
    from _tutorial import run_page
    monkeypatch.chdir(tmp_path)
    (tmp_path / "examples").symlink_to(root / "examples")
    ns = run_page(root / "docs" / "deploy.md")
    assert ns["worst"] <= 1e-9 and (tmp_path / "cartpole_c" / "libcartpole.a").is_file()
