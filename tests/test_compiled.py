"""The compiled (CasADi) per-step evaluation against the NumPy path it replaces."""

import numpy as np
import pytest

from ltvmpc import LTVMPC, ConfigurationError, ModelError
from ltvmpc.uam import UAMPipeModel
from ltvmpc.models import Model
from ltvmpc.uam import run_uam, uam_controller, uam_scenario
from ltvmpc.stages import linearize_stages


XR = np.zeros((8, 2))  # zero state references (N = 7)


def _arrays(data):
    """The per-step arrays of a StageData."""
    return [data.A, data.B, data.c, data.C, data.D, data.d]


def _states(ctrl, n=25, seed=0):
    """Trajectories the controller really linearises along: a short closed loop, shifted plans."""
    rng = np.random.default_rng(seed)
    out = []
    x = np.array([np.deg2rad(25.0), 0.0])
    D = np.full((ctrl.N, 1), 3.0)
    for _ in range(n):
        Xb, Ub, _ = ctrl.trajectory(x, ctrl.references())
        out.append((x.copy(), Xb.copy(), Ub.copy(), D + rng.normal(0, 0.5, D.shape)))
        plan = ctrl.step(x, D)
        x = ctrl.model.step(x, plan.u, D[0]) + rng.normal(0, 1e-3, 2)
    return out


@pytest.mark.parametrize("horizon", [1, 7, 40])
def test_compiled_stage_data_equal_the_numpy_linearisation(horizon):
    ctrl = uam_controller(2, solver="piqp", horizon=horizon)
    assert ctrl.evaluation == "compiled"
    for x, Xb, Ub, D in _states(ctrl, 10):
        ref = linearize_stages(ctrl.model, x, Xb, Ub, D)
        got = ctrl.compiled.stages(x, Xb, Ub, D)
        for key in ("A", "B", "c", "C", "D", "d"):
            np.testing.assert_allclose(getattr(got, key), getattr(ref, key), rtol=1e-11, atol=1e-11)
        for a, b in zip(ctrl.qp.stage0_rows(got, x), ctrl.qp.stage0_rows(ref, x)):  # compiled, then NumPy
            np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11)
        assert got.rows0 is not None and ref.rows0 is None
        # and so the sparse QPs built from them
        a, b = ctrl.qp.assemble(got), ctrl.qp.assemble(ref)
        for u, v in ((a.A_data, b.A_data), (a.b, b.b), (a.G_data, b.G_data), (a.h, b.h)):
            np.testing.assert_allclose(u, v, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("horizon", [2, 7])
def test_compiled_condensed_qp_equals_the_numpy_condensing(horizon):
    ctrl = uam_controller(2, solver="qpsolvers:daqp", horizon=horizon, formulation="condensed")
    assert ctrl.compiled.condensed_compiled
    rng = np.random.default_rng(3)
    refs = ctrl.qp.references(x_ref=0.05 * rng.standard_normal((horizon + 1, 2)), u_ref=np.full((horizon, 3), 0.2))
    for x, Xb, Ub, D in _states(ctrl, 10):
        ref, (Gam, om) = ctrl.condensed.build(linearize_stages(ctrl.model, x, Xb, Ub, D), refs)
        facets, scale = ctrl.compiled.polygon  # a QP-only backend: the polygon rows come compiled too
        got, (Gam2, om2) = ctrl.condensed.from_values(ctrl.compiled.condensed(x, Xb, Ub, D, refs.x)[:-2], refs,
                                                       (facets, scale))
        (Gl, hl, err), (Gl_ref, hl_ref, err_ref) = got.linear_part(facets), ref.linear_part(facets)
        assert Gl.shape == Gl_ref.shape == (ref.G.shape[0] + facets, ref.n) and err == pytest.approx(err_ref)
        for a, w in ((got.P, ref.P), (got.q, ref.q), (got.G, ref.G), (got.h, ref.h), (Gam2, Gam), (om2, om),
                     (got.cones[0].F, ref.cones[0].F), (got.cones[0].f, ref.cones[0].f), (Gl, Gl_ref), (hl, hl_ref)):
            np.testing.assert_allclose(a, w, rtol=1e-10, atol=1e-10)


def test_native_cone_backends_get_no_compiled_polygon_rows():
    ctrl = uam_controller(2, solver="clarabel", formulation="condensed")
    assert ctrl.compiled.condensed_compiled and ctrl.compiled.polygon is None
    assert ctrl.step([0.3, 0.0], np.full((7, 1), 2.0)).ok


def test_large_condensed_horizons_fall_back_to_numpy_condensing():
    ctrl = uam_controller(2, solver="qpsolvers:daqp", horizon=40, formulation="condensed")
    assert ctrl.evaluation == "compiled" and not ctrl.compiled.condensed_compiled
    assert ctrl.step([0.3, 0.0], np.full((40, 1), 2.0)).ok


@pytest.mark.parametrize("solver,formulation", [("osqp", "sparse"), ("qpsolvers:daqp", "condensed")])
def test_compiled_and_numpy_closed_loops_agree(solver, formulation):
    sc = uam_scenario(2, duration=3.0)
    a = run_uam(uam_controller(2, solver=solver, formulation=formulation), sc)
    b = run_uam(uam_controller(2, solver=solver, formulation=formulation, evaluation="numpy"), sc)
    np.testing.assert_allclose(a.x, b.x, atol=1e-7)
    assert a.summary()["solver_failures"] == b.summary()["solver_failures"] == 0


class Pendulum(Model):
    """Torque-driven pendulum without disturbances (nd = 0), numeric and symbolic forms."""

    def __init__(self, wrong_symbolic: bool = False, custom_step: bool = False):
        super().__init__(nx=2, nu=1, nd=0, ts=0.02, u_lb=[-5.0], u_ub=[5.0], x_lb=[-1.0, -np.inf],
                         x_ub=[1.0, np.inf], constraint_names=["rate+"], soft_constraints=[False])
        self.wrong = wrong_symbolic
        if custom_step:
            self.step = lambda x, u, d: np.asarray(x) + self.ts * self.f(x, u, d)

    def f(self, x, u, d):
        return np.array([x[1], 9.81 * np.sin(x[0]) - 0.1 * x[1] + u[0]])

    def f_symbolic(self, x, u, d, ops):
        return [x[1], (10.5 if self.wrong else 9.81) * ops.sin(x[0]) - 0.1 * x[1] + u[0]]

    def constraints(self, x, u, d):
        return np.array([x[1] + 0.5 * u[0] - 3.0])

    def constraints_symbolic(self, x, u, d, ops):
        return [x[1] + 0.5 * u[0] - 3.0]


def test_user_model_without_disturbance_is_compiled_and_balances():
    ctrl = LTVMPC(Pendulum(), 15, Q=np.diag([10.0, 1.0]), R=np.diag([0.1]), sigma=1.0, beta=2.0, solver="piqp")
    assert ctrl.evaluation == "compiled"
    ref = LTVMPC(Pendulum(), 15, Q=np.diag([10.0, 1.0]), R=np.diag([0.1]), sigma=1.0, beta=2.0, solver="piqp",
                 evaluation="numpy")
    x = np.array([0.3, 0.0])
    for _ in range(60):
        p, q = ctrl.step(x), ref.step(x)
        assert p.ok and q.ok
        np.testing.assert_allclose(p.u, q.u, atol=1e-6)  # numpy path: finite-difference Jacobians
        x = ctrl.model.step(x, p.u, np.zeros(0))
    assert abs(x[0]) < 0.05


def test_a_symbolic_model_that_disagrees_with_the_numeric_one_is_refused():
    with pytest.raises(ModelError, match="disagree"):
        LTVMPC(Pendulum(wrong_symbolic=True), 5, solver="piqp", beta=None)
    # the numpy path still works (it uses the numeric model only)
    assert LTVMPC(Pendulum(wrong_symbolic=True), 5, solver="piqp", beta=None, evaluation="numpy").step([0.1, 0]).ok


def test_compiled_evaluation_needs_symbolic_dynamics_and_the_euler_step():
    import sys
    sys.path.insert(0, "examples")
    import cartpole
    class NumericCartPole(cartpole.CartPole):  # f and g given numerically only
        def f(self, x, u, d):
            return np.array(cartpole.CartPole.f_symbolic(self, x, u, d, np), dtype=float)

        def f_symbolic(self, x, u, d, ops):
            raise NotImplementedError

    assert LTVMPC(NumericCartPole(), 10, solver="piqp", beta=None).evaluation == "numpy"
    with pytest.raises(ConfigurationError, match="f_symbolic"):
        LTVMPC(NumericCartPole(), 10, solver="piqp", beta=None, evaluation="compiled")
    assert LTVMPC(Pendulum(custom_step=True), 5, solver="piqp", beta=None).evaluation == "numpy"
    with pytest.raises(ConfigurationError, match="evaluation"):
        LTVMPC(UAMPipeModel(), 5, sigma=0.15, beta=1.1, solver="piqp", evaluation="fast")


def _have_compiler():
    import os
    import shutil
    return bool(os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc"))


@pytest.mark.skipif(not _have_compiler(), reason="evaluation='jit' needs a C compiler")
def test_jit_evaluation_matches_the_compiled_one_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("LTVMPC_CACHE", str(tmp_path))
    a = uam_controller(2, solver="daqp", formulation="condensed", evaluation="jit")
    assert a.evaluation == "jit" and len(list(tmp_path.glob("*.so"))) == 2  # sparse and condensed functions
    assert len({p.name.split("_step_")[1] for p in tmp_path.glob("*.so")}) == 2
    b = uam_controller(2, solver="daqp", formulation="condensed")
    x, Xb, Ub, D = _states(b, 5)[-1]
    for got, want in zip(a.compiled.condensed(x, Xb, Ub, D, XR), b.compiled.condensed(x, Xb, Ub, D, XR)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    for got, want in zip(_arrays(a.compiled.stages(x, Xb, Ub, D)), _arrays(b.compiled.stages(x, Xb, Ub, D))):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    mtime = {p: p.stat().st_mtime for p in tmp_path.glob("*.so")}
    uam_controller(2, solver="daqp", formulation="condensed", evaluation="jit")  # loads the cached libraries
    assert {p: p.stat().st_mtime for p in tmp_path.glob("*.so")} == mtime
    # a second configuration in the same process gets its own library and its own values
    c1 = uam_controller(1, solver="osqp", evaluation="jit")
    n1 = uam_controller(1, solver="osqp")
    for got, want in zip(_arrays(c1.compiled.stages(x, Xb, Ub, D)), _arrays(n1.compiled.stages(x, Xb, Ub, D))):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    for got, want in zip(_arrays(a.compiled.stages(x, Xb, Ub, D)), _arrays(b.compiled.stages(x, Xb, Ub, D))):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(not _have_compiler(), reason="evaluation='jit' needs a C compiler")
def test_jit_optimisation_levels(tmp_path, monkeypatch):
    """The stage function (one stage mapped over the horizon) is compiled with -O3 at any horizon; the
    condensed function, written out, with -O1 up to JIT_O1_LIMIT instructions and -O0 above (gcc -O1 is
    superlinear on it), with the same values."""
    import ltvmpc.compiled as comp
    import ltvmpc.native as native
    monkeypatch.setenv("LTVMPC_CACHE", str(tmp_path))
    seen = []
    real = native.build_library
    monkeypatch.setattr(native, "build_library", lambda c, stem, flags=("-O1",), **kw: (seen.append(flags),
                                                                                          real(c, stem, flags, **kw))[1])
    monkeypatch.setattr(comp, "JIT_O1_LIMIT", 10 ** 9)
    small = uam_controller(2, solver="daqp", formulation="condensed", evaluation="jit")
    monkeypatch.setattr(comp, "JIT_O1_LIMIT", 100)
    large = uam_controller(2, solver="daqp", formulation="condensed", evaluation="jit", horizon=6)
    long = uam_controller(2, solver="osqp", evaluation="jit", horizon=60)
    assert seen == [("-O3",), ("-O1",), ("-O3",), ("-O0",), ("-O3",)]
    ref = uam_controller(2, solver="daqp", formulation="condensed", horizon=6)
    x, Xb, Ub, D = _states(ref, 5)[-1]
    for got, want in zip(large.compiled.condensed(x, Xb, Ub, D, XR[:7]), ref.compiled.condensed(x, Xb, Ub, D, XR[:7])):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert small.compiled.condensed_compiled and long.step([0.3, 0.0], np.full((60, 1), 2.0)).ok


class _Capped(Pendulum):
    """The pendulum with a second path row on the state alone, kept on the terminal state too."""

    def __init__(self):
        Model.__init__(self, nx=2, nu=1, nd=0, ts=0.02, u_lb=[-5.0], u_ub=[5.0], x_lb=[-1.0, -np.inf],
                       x_ub=[1.0, np.inf], constraint_names=["rate+", "angle"], soft_constraints=[False, True])
        self.wrong = False

    def constraints(self, x, u, d):
        return np.array([x[1] + 0.5 * u[0] - 3.0, x[0] ** 2 - 0.5])

    def constraints_symbolic(self, x, u, d, ops):
        return [x[1] + 0.5 * u[0] - 3.0, x[0] ** 2 - 0.5]


class _Free(Pendulum):
    """The pendulum without path rows."""

    def __init__(self):
        Model.__init__(self, nx=2, nu=1, nd=0, ts=0.02, u_lb=[-5.0], u_ub=[5.0])
        self.wrong = False

    def constraints(self, x, u, d):
        return np.zeros(0)

    def constraints_symbolic(self, x, u, d, ops):
        return []


@pytest.mark.skipif(not _have_compiler(), reason="evaluation='jit' needs a C compiler")
@pytest.mark.parametrize("case", ["uam-1", "uam-7", "uam-40", "pendulum", "terminal-rows", "no-rows"])
def test_jit_stage_function_equals_the_written_out_graph(case, tmp_path, monkeypatch):
    """The mapped jit stage function gives the written-out graph's values (CasADi's virtual machine), with
    disturbances and without, with terminal rows and without rows, and stage 0's rows at the measured state."""
    monkeypatch.setenv("LTVMPC_CACHE", str(tmp_path))
    if case.startswith("uam"):
        N = int(case.split("-")[1])
        make = lambda ev: uam_controller(2, solver="piqp", horizon=N, evaluation=ev)
    else:
        model = {"pendulum": Pendulum, "terminal-rows": _Capped, "no-rows": _Free}[case]
        make = lambda ev: LTVMPC(model(), 9, Q=np.diag([10.0, 1.0]), R=np.diag([0.1]), sigma=1.0, beta=None,
                                 solver="piqp", evaluation=ev, terminal_constraints=case == "terminal-rows")
    jit, vm = make("jit"), make("compiled")
    assert jit.qp.terminal_rows == (case == "terminal-rows")
    rng = np.random.default_rng(7)
    nd = max(jit.model.nd, 1)
    for _ in range(3):
        x = rng.normal(0.0, 0.2, jit.model.nx)
        Xb = rng.normal(0.0, 0.2, (jit.N + 1, jit.model.nx))
        Ub = rng.normal(0.0, 0.5, (jit.N, jit.model.nu))
        D = rng.uniform(0.0, 3.0, (jit.N, nd))
        got, want = jit.compiled.stages(x, Xb, Ub, D), vm.compiled.stages(x, Xb, Ub, D)
        np.testing.assert_allclose(got.flat, want.flat, rtol=1e-12, atol=1e-12)
        for a, b in zip(got.rows0, want.rows0):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    assert jit.step(np.array([0.1, 0.0]), None if jit.model.nd == 0 else np.full((jit.N, 1), 2.0)).ok


def test_jit_without_a_compiler_is_a_clear_error(monkeypatch):
    import shutil
    monkeypatch.setenv("CC", "")
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(ConfigurationError, match="C compiler"):
        uam_controller(2, solver="osqp", evaluation="jit")
