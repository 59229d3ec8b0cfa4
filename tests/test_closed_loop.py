"""Closed loop on the true (RK4, mass-mismatched, noisy) plant: the acceptance runs of the core issue."""

import numpy as np
import pytest

from conftest import REQUIRED_SOLVERS
from ltvmpc.uam import run_uam, uam_controller, uam_scenario


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("solver", REQUIRED_SOLVERS)
def test_paper_case_stabilises_without_violations(case, solver):
    res = run_uam(uam_controller(case, solver=solver), uam_scenario(case))
    s = res.summary()
    assert s["final_tilt_deg"] < 0.3
    assert s["max_margin_violation"] <= 0.0  # the four margins on the true plant, every step
    assert s["solver_failures"] == 0
    assert np.all(res.u[:, 0] >= -10) and np.all(res.u[:, 0] <= 10)
    assert s["settling_time_s"] is not None and s["settling_time_s"] < 8.0


def test_solvers_give_the_same_closed_loop():
    runs = {s: run_uam(uam_controller(2, solver=s), uam_scenario(2, duration=3.0))
            for s in REQUIRED_SOLVERS + ("qpsolvers:clarabel",)}
    tilt = {s: np.rad2deg(r.x[:, 0]) for s, r in runs.items()}
    # the QP-only solvers solve the same QP (ellipse as a 16-gon): the same trajectory
    for s in ("osqp", "proxsuite", "qpsolvers:clarabel"):
        np.testing.assert_allclose(tilt[s], tilt["piqp"], atol=1e-4, err_msg=s)
    # native clarabel takes the exact ellipse, a slightly larger set (16-gon radial gap 1.9%): close
    # while the terminal set is active, identical once it is not
    np.testing.assert_allclose(tilt["clarabel"], tilt["piqp"], atol=0.1)
    assert abs(tilt["clarabel"][-1] - tilt["piqp"][-1]) < 1e-3


def test_same_seed_same_run_and_seed_matters():
    a = run_uam(uam_controller(2, solver="piqp"), uam_scenario(2, duration=4.0, seed=3))
    b = run_uam(uam_controller(2, solver="piqp"), uam_scenario(2, duration=4.0, seed=3))
    c = run_uam(uam_controller(2, solver="piqp"), uam_scenario(2, duration=4.0, seed=4))
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


def test_plant_is_not_the_prediction_model():
    """Model/plant mismatch is real: the RK4 plant and the Euler prediction differ over one sample."""
    from ltvmpc.uam import UAMPipeModel
    from ltvmpc.plant import Plant
    m = UAMPipeModel()
    x, u = np.array([0.4, 0.0]), np.zeros(3)
    plant = Plant(m, lambda t: np.zeros((np.size(t), 1)))
    assert np.abs(plant.advance(x, u, 0.0, 0.02) - m.step(x, u, np.zeros(1))).max() > 1e-4


def test_hold_wind_knowledge_also_stabilises():
    s = run_uam(uam_controller(1, solver="piqp"), uam_scenario(1, wind_knowledge="hold")).summary()
    assert s["final_tilt_deg"] < 0.3 and s["max_margin_violation"] <= 0 and s["solver_failures"] == 0


def test_paper_sigma_stalls_far_from_upright():
    """Documented finding: with the DARE P, the paper's sigma = 0.15 lets the loop stall near 11 deg."""
    s = run_uam(uam_controller(1, solver="piqp", sigma=0.15), uam_scenario(1)).summary()
    assert s["final_tilt_deg"] > 5.0


@pytest.mark.parametrize("native,generic", [("osqp", "qpsolvers:osqp"), ("piqp", "qpsolvers:piqp"),
                                            ("proxsuite", "qpsolvers:proxqp"), ("clarabel", "qpsolvers:clarabel")])
def test_persistent_and_generic_paths_give_the_same_closed_loop_summary(native, generic):
    a = run_uam(uam_controller(2, solver=native), uam_scenario(2)).summary()
    b = run_uam(uam_controller(2, solver=generic), uam_scenario(2)).summary()
    # clarabel native takes the exact ellipse, qpsolvers:clarabel the 16-gon: same end state, same counts
    tol = 1e-3 if native == "clarabel" else 1e-6
    assert abs(a["final_tilt_deg"] - b["final_tilt_deg"]) < tol
    assert a["solver_failures"] == b["solver_failures"] == 0
    assert a["settling_time_s"] == pytest.approx(b["settling_time_s"], abs=0.021)
    assert a["max_margin_violation"] == pytest.approx(b["max_margin_violation"], abs=1e-6)
