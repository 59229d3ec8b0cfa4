"""Bad and odd inputs against this round's features, as a user new to ltvmpc would give them: variable scaling
(``LTVMPC(..., x_scale=, u_scale=)``), the generic ``SimulationResult`` summary, figure and files, the moved UAM
names, and the compiled merit of ``LTVMPC(iterations > 1)``. Each test failed on the code before its fix."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "examples"))

from cartpole import CartPole  # noqa: E402

from ltvmpc import LTVMPC, LinearModel, Model, Plant, SimulationResult, simulate  # noqa: E402
from ltvmpc.exceptions import ConfigurationError, ModelError, ShapeError  # noqa: E402

CART = dict(horizon=8, Q=[10.0, 1.0, 10.0, 1.0], R=[0.1])
CART_SCALES = dict(x_scale=[0.5, 2.0, 0.3, 3.0], u_scale=[10.0])


# ------------------------------------------------------------------------------------------------ scaling
@pytest.mark.parametrize("kwargs", [dict(x_scale=True), dict(u_scale=False), dict(x_scale=np.ones(4, bool))],
                         ids=["True", "False", "bool array"])
def test_a_bool_scale_is_refused_not_read_as_one(kwargs):
    """``x_scale=True`` (meaning "scale it, please") read as 1, i.e. no scaling, without a word; a flag is not a
    magnitude: ConfigurationError naming the scale and pointing to 'auto'."""
    name = next(iter(kwargs))
    with pytest.raises(ConfigurationError, match=f"{name}.*'auto'.*bool"):
        LTVMPC(CartPole(), **CART, **kwargs)


@pytest.mark.parametrize("kwargs", [dict(x_scale=1e300), dict(x_scale=1e-300), dict(u_scale=1e300),
                                    dict(u_scale=1e-300), dict(x_scale=[1.0, 1.0, 5e-324, 1.0])],
                         ids=["x huge", "x tiny", "u huge", "u tiny", "x subnormal"])
def test_a_scale_whose_square_overflows_is_refused_naming_it(kwargs):
    """Scales of 1e300 or 1e-300 gave errors about things the user had right (``Q must be finite``, ``R must
    be positive definite``, the DARE has no solution, the model returned inf): the scaled weights overflowed.
    Now: ConfigurationError naming the scale and its range, before anything is built."""
    name = next(iter(kwargs))
    with pytest.raises(ConfigurationError, match=f"{name} must lie within"):
        LTVMPC(CartPole(), **CART, **kwargs)


def test_auto_scale_from_an_absurd_bound_is_refused_naming_auto():
    """``x_scale="auto"`` reads the bounds; a bound of 1e200 gives a scale whose square overflows."""
    model = LinearModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], 0.1, [-1.0], [1.0], x_lb=[-1e200, -2.0],
                        x_ub=[1e200, 2.0])
    with pytest.raises(ConfigurationError, match="x_scale='auto'.*must lie within"):
        LTVMPC(model, horizon=5, x_scale="auto")


@pytest.mark.parametrize("name,value", [("Q", np.ones((8, 3, 3))), ("P", np.ones((2, 3, 3)))])
def test_a_stacked_weight_of_the_wrong_size_is_a_shape_error_when_scaled(name, value):
    """A 3-D weight of the wrong size raised NumPy's broadcasting ValueError from the scaling, where the
    unscaled controller raises a ShapeError naming the weight."""
    with pytest.raises(ShapeError, match=name):
        LTVMPC(CartPole(), horizon=8, **{name: value}, **CART_SCALES)


@pytest.mark.parametrize("name", ["Q", "R", "R_delta"])
def test_a_weight_that_is_not_numbers_is_a_configuration_error_when_scaled(name):
    with pytest.raises(ConfigurationError, match=name):
        LTVMPC(CartPole(), horizon=8, **{name: "diag"}, **CART_SCALES)


def test_check_of_a_scaled_controller_says_its_findings_are_in_scaled_units():
    """``ctrl.check(x)`` reviews the scaled problem (docs/scaling.md) but printed its operating point and sizes
    as numbers without saying so (the reactor's temperatures of ~135 degC shown as 1.36); its first finding
    now says which units the report speaks in, with the scales."""
    ctrl = LTVMPC(CartPole(), **CART, **CART_SCALES)
    report = ctrl.check([0.0, 0.0, 0.2, 0.0])
    first = report.findings[0]
    assert first.topic == "scaled units" and first.severity == "info"
    assert "x_scale=[0.5, 2.0, 0.3, 3.0]" in first.message and "u_scale=[10.0]" in first.message
    assert report.ok  # (an info, not a warning)
    assert "scaled units" not in str(LTVMPC(CartPole(), **CART).check())  # (only the scaled controller says it)


def test_a_scaled_controller_has_the_compiled_merit_of_any_ltvmpc():
    """``ctrl.compiled_merit`` (public on every LTVMPC) raised AttributeError on a scaled controller."""
    ctrl = LTVMPC(CartPole(), **CART, iterations=2, **CART_SCALES)
    assert ctrl.compiled_merit is not None and ctrl.compiled_merit is ctrl.inner.compiled_merit
    assert LTVMPC(CartPole(), **CART, **CART_SCALES).compiled_merit is None  # (iterations = 1: none)


def test_a_setting_changed_on_a_scaled_controller_reaches_the_controller_that_steps():
    """``ctrl.iterations = 4`` on a scaled controller set the outer copy only: the inner controller, which
    steps, kept 1, silently (on an unscaled LTVMPC the same line takes effect)."""
    ctrl = LTVMPC(CartPole(), **CART, evaluation="numpy", **CART_SCALES)
    ctrl.iterations, ctrl.tol, ctrl.on_model_error = 4, 1e-6, "raise"
    assert (ctrl.inner.iterations, ctrl.inner.tol, ctrl.inner.on_model_error) == (4, 1e-6, "raise")
    assert ctrl.step([0.0, 0.0, 0.2, 0.0]).iterations > 1


# ------------------------------------------------------------------------------------------------ the moved UAM names
@pytest.mark.parametrize("statement", ["from ltvmpc import UAMPipeModel", "from ltvmpc.models import UAMParams",
                                       "from ltvmpc import Wind, WindParams"])
def test_from_package_import_moved_name_warns_once_per_name(statement):
    """``from ltvmpc import UAMPipeModel`` warned twice on its line (the import system probes the name with
    hasattr before the statement reads it); once per name now, pointing to the new path."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exec(statement, {})
    dep = [w for w in caught if issubclass(w.category, DeprecationWarning)]
    names = statement.split(" import ")[1].split(", ")
    assert len(dep) == len(names), [str(w.message) for w in dep]
    for w, n in zip(dep, names):
        assert f"from ltvmpc.uam import {n}" in str(w.message)


def test_the_old_and_new_names_are_the_same_class():
    from ltvmpc.uam import UAMParams, UAMPipeModel
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from ltvmpc import UAMPipeModel as Old
        from ltvmpc.models.uam_pipe import UAMPipeModel as Older
    assert Old is UAMPipeModel and Older is UAMPipeModel
    assert isinstance(Old(UAMParams()), UAMPipeModel)


# ------------------------------------------------------------------------------------------------ results
def _linear() -> LinearModel:
    return LinearModel([[1.0, 0.1], [0.0, 1.0]], [[0.005, 0.0], [0.1, 0.1]], 0.1, [-1.0, -1.0], [1.0, 1.0])


def test_a_one_step_run_reports_its_sample_time():
    """A run of one step has one time, so ``res.ts`` (read from two times) was 0.0 in the summary and the
    figure's sample-time line; it is the model's now."""
    model = _linear()
    res = simulate(LTVMPC(model, horizon=5), Plant(model), [1.0, 0.0], 1)
    assert res.ts == pytest.approx(0.1) and res.summary()["ts"] == pytest.approx(0.1)


def test_an_empty_log_has_a_summary_and_a_figure(tmp_path):
    """``SimulationResult.allocate(model, 0, ...)`` (a loop that was stopped before its first step) raised
    IndexError from summary() and plot(); its summary now says 0 steps, no errors, no times."""
    res = SimulationResult.allocate(_linear(), 0, {"solver": "none"})
    s = res.summary()
    assert s["steps"] == 0 and s["final_error"] is None and s["step_time_ms"]["median"] is None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # (matplotlib: an empty axis has equal limits)
        assert res.plot(tmp_path / "empty.png").exists()


@pytest.fixture(scope="module")
def short_run():
    model = _linear()
    return simulate(LTVMPC(model, horizon=5), Plant(model), [1.0, 0.0], 3)


@pytest.mark.parametrize("method", ["plot", "save_json", "save_csv"])
def test_writing_a_result_to_a_folder_is_refused_naming_it(short_run, tmp_path, method):
    """A folder as the path raised IsADirectoryError from the final rename, after the figure was drawn."""
    with pytest.raises(ConfigurationError, match="is a folder"):
        getattr(short_run, method)(tmp_path)
    assert list(tmp_path.iterdir()) == []  # (no temporary file left behind)


def test_a_figure_format_matplotlib_does_not_write_is_refused_before_drawing(short_run, tmp_path):
    with pytest.raises(ConfigurationError, match=r"\.xyz"):
        short_run.plot(tmp_path / "run.xyz")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------------ compiled merit
class _Pendulum(Model):
    """A damped pendulum with its own step (numeric and symbolic), no rows."""

    def __init__(self) -> None:
        super().__init__(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-1.0], u_ub=[1.0], x_lb=[-2.0, -2.0], x_ub=[2.0, 2.0])

    def step_symbolic(self, x, u, d, ops):
        return [x[0] + 0.1 * x[1], x[1] + 0.1 * (-ops.sin(x[0]) - 0.1 * x[1] + u[0])]

    def step(self, x, u, d):
        return np.array(_Pendulum.step_symbolic(self, x, u, d, np), float)

    def constraints(self, x, u, d):
        return np.zeros(0)

    def constraints_symbolic(self, x, u, d, ops):
        return []


class _BrokenSymbolic(_Pendulum):
    """Its symbolic step has a bug that raises a RuntimeError with CasADi symbols."""

    def step_symbolic(self, x, u, d, ops):
        if ops is not np:
            raise RuntimeError("boom in my symbolic step")
        return super().step_symbolic(x, u, d, ops)


class _Disagreeing(_Pendulum):
    """Its numeric step adds 0.05 to the velocity, its symbolic step does not; its analytic linearisation
    matches the symbolic step, so the compiled stage function's check (which compares ``linearize``) passes."""

    def step(self, x, u, d):
        return super().step(x, u, d) + np.array([0.0, 0.05])

    def linearize(self, x, u, d):
        A = np.array([[1.0, 0.1], [-0.1 * np.cos(x[0]), 0.99]])
        B = np.array([[0.0], [0.1]])
        F = np.array(_Pendulum.step_symbolic(self, x, u, d, np), float)
        return A, B, F - A @ x - B @ u

    def linearize_batch(self, X, U, D):
        out = [self.linearize(X[k], U[k], D[k]) for k in range(len(U))]
        return tuple(np.array(z) for z in zip(*out))


@pytest.mark.parametrize("evaluation", ["auto", "compiled"])
def test_a_symbolic_step_that_raises_is_a_model_error_naming_the_model(evaluation):
    """A RuntimeError (or any error but the "not available" ones) from the model's step_symbolic came out of
    the constructor as it was; it is a ModelError naming the model and the way out (evaluation='numpy')."""
    with pytest.raises(ModelError, match="_BrokenSymbolic.step_symbolic.*RuntimeError.*evaluation='numpy'"):
        LTVMPC(_BrokenSymbolic(), horizon=5, iterations=3, evaluation=evaluation)
    ctrl = LTVMPC(_BrokenSymbolic(), horizon=5, iterations=3, evaluation="numpy")  # (the way out works)
    assert np.isfinite(ctrl.step([0.5, 0.0]).u).all()


def test_numeric_and_symbolic_steps_that_disagree_are_refused_with_iterations():
    """With iterations > 1 the line search simulates the compiled symbolic step; a model whose numeric step
    differs from it was accepted, and the iterations silently ran on another model than the plant's (and
    than evaluation='numpy'). The compiled merit checks itself at construction now, as the stage function
    does."""
    with pytest.raises(ModelError, match="_Disagreeing.*disagree.*largest difference 0.05.*evaluation='numpy'"):
        LTVMPC(_Disagreeing(), horizon=5, iterations=3)
    ctrl = LTVMPC(_Disagreeing(), horizon=5, iterations=3, evaluation="numpy")  # (numeric throughout)
    assert ctrl.compiled_merit is None and np.isfinite(ctrl.step([0.5, 0.0]).u).all()
    assert LTVMPC(_Pendulum(), horizon=5, iterations=3).compiled_merit is not None  # (a consistent model passes)


def test_a_refused_nmpc_step_changes_no_weight():
    """NMPC.step checks Q, R, W and y_ref before keeping any: a bad R leaves the new Q unkept, a bad Q the
    new W and y_ref (the LTVMPC rule)."""
    from test_output_cost import N as NT, TipCartPole, _weights
    from ltvmpc import NMPC
    Q, R, W = _weights()
    nm = NMPC(TipCartPole(), NT, Q=Q, R=R, W=W)
    before = (nm.Q_stages.copy(), nm.R_stages.copy(), nm.W_stages.copy())
    with pytest.raises(ShapeError, match="R"):
        nm.step([0.0, 0.0, 0.1, 0.0], Q=2.0 * Q, R=np.ones(5))
    with pytest.raises(ShapeError, match="Q"):
        nm.step([0.0, 0.0, 0.1, 0.0], Q=np.ones(7), W=2.0 * W, y_ref=np.ones(3))
    for a, b in zip((nm.Q_stages, nm.R_stages, nm.W_stages), before):
        np.testing.assert_array_equal(a, b)


def test_iterations_set_after_construction_leave_the_one_qp_fast_path():
    """ctrl.iterations = 5 on a controller built for the native one-QP step: the steps iterate (the Python
    step), not one QP reported as converged."""
    import cartpole
    ctrl = LTVMPC(cartpole.CartPole(), 15, Q=[10.0, 1.0, 10.0, 1.0], R=[0.1], solver="riccati")
    assert ctrl.native_step
    x = np.array([0.1, 0.0, 0.3, 0.0])
    assert ctrl.step(x).iterations == 1
    ctrl.iterations = 5
    p = ctrl.step(x)
    assert p.iterations > 1 and len(p.iteration_status) == p.iterations


def test_a_scaled_controller_reports_its_stage_weights_physically():
    from test_output_cost import N as NT, TipCartPole, _weights
    Q, R, W = _weights()
    ctrl = LTVMPC(TipCartPole(), NT, Q=Q, R=R, W=W, x_scale=[0.5, 2.0, 0.3, 3.0], u_scale=[10.0])
    np.testing.assert_allclose(ctrl.Q_stages, Q, rtol=1e-12)
    np.testing.assert_allclose(ctrl.R_stages, R, rtol=1e-12)
    assert ctrl.output_cost is ctrl.inner.output_cost
    ctrl.step([0.0, 0.0, 0.1, 0.0], Q=2.0 * Q)
    np.testing.assert_allclose(ctrl.Q_stages, 2.0 * Q, rtol=1e-12)
    with pytest.raises(ConfigurationError, match="step"):
        ctrl.Q_stages = Q
