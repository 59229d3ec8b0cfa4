"""Bad input raises the project's own exceptions, naming the value and what would be valid."""

import numpy as np
import pytest

from conftest import CASE1_Q, CASE1_R
from ltvmpc import (LTVMPC, ConfigurationError, LTVMPCError, NonFiniteError, ShapeError, SolverNotFoundError)
from ltvmpc.uam import UAMPipeModel
from ltvmpc.cli import main
from ltvmpc.uam import run_uam, uam_controller, uam_scenario


def ctrl(**kw):
    args = dict(Q=CASE1_Q, R=CASE1_R, solver="piqp")
    args.update(kw)
    return LTVMPC(UAMPipeModel(), **args)


@pytest.mark.parametrize("kw,match", [
    (dict(Q=[[0.5, 0.1], [0.0, 0.04]]), "Q must be symmetric"),
    (dict(Q=np.diag([0.5, -0.04])), "Q must be positive semidefinite"),
    (dict(R=np.diag([0.1, 0.0, 0.2])), "R must be positive definite"),
    (dict(R=np.eye(2)), r"R .*shape"),
    (dict(P=np.diag([1.0, -1.0])), "P must be positive semidefinite"),
    (dict(P=np.diag([1.0, 0.0]), beta=1.1), "terminal ellipse .* positive definite terminal weight, but the P you passed"),
    (dict(Q=np.diag([np.nan, 1.0])), "Q must be finite"),
    (dict(horizon=0), "horizon must be an integer >= 1"),
    (dict(horizon=2.5), "horizon must be an integer"),
    (dict(sigma=-1.0), "sigma"),
    (dict(beta=0.0), "beta"),
    (dict(solver="nope"), "installed solvers are"),
])
def test_bad_controller_arguments(kw, match):
    with pytest.raises(ConfigurationError, match=match):
        ctrl(**kw)


def test_bad_sample_time():
    with pytest.raises(ConfigurationError, match="ts"):
        UAMPipeModel(ts=0.0)
    with pytest.raises(ConfigurationError, match="ts"):
        UAMPipeModel(ts=-0.01)


@pytest.mark.parametrize("x,exc", [([np.nan, 0.0], NonFiniteError), ([0.1, np.inf], NonFiniteError),
                                   ([0.1, 0.0, 0.0], ShapeError), ([[0.1, 0.0]], ShapeError),
                                   # (float64 arrays of the right shape take the checks' shortcut)
                                   (np.array([np.nan, 0.0]), NonFiniteError), (np.array([0.1, -np.inf]), NonFiniteError),
                                   (np.zeros(3), ShapeError), (np.zeros((1, 2)), ShapeError)])
def test_bad_state_rejected(x, exc):
    with pytest.raises(exc, match="state x"):
        ctrl().step(x)


def test_bad_disturbance_shape():
    with pytest.raises(ShapeError, match=r"\(7, 1\)"):
        ctrl().step([0.1, 0.0], np.zeros((3, 1)))


@pytest.mark.parametrize("d", [np.full((7, 1), np.nan), np.array([np.inf]), [[np.nan]] * 7])
def test_non_finite_forecast_rejected(d):
    with pytest.raises(NonFiniteError, match="disturbance d"):
        ctrl().step(np.array([0.1, 0.0]), d)


@pytest.mark.parametrize("kw,match", [(dict(theta0_deg=31.0), r"\[-30, 30\] deg"),
                                      (dict(theta0_deg=np.nan), "theta0"),
                                      (dict(case=3), "case must be 1 or 2"),
                                      (dict(wind_knowledge="oracle"), "preview, hold"),
                                      (dict(duration=0.0), "duration"),
                                      (dict(mass_factor=-1.0), "mass_factor")])
def test_bad_scenarios(kw, match):
    with pytest.raises(ConfigurationError, match=match):
        uam_scenario(**kw)


def test_every_error_is_an_ltvmpc_error():
    for exc in (ConfigurationError, ShapeError, NonFiniteError, SolverNotFoundError):
        assert issubclass(exc, LTVMPCError) and issubclass(exc, ValueError)


def test_controller_and_scenario_sample_times_must_match():
    with pytest.raises(ConfigurationError, match="ts"):
        run_uam(uam_controller(1, solver="piqp", ts=0.03), uam_scenario(1, ts=0.02, duration=0.1))


@pytest.mark.parametrize("argv,msg", [(["simulate", "--theta0", "45"], "argument --theta0: must be a number in [-30, 30]"),
                                      (["simulate", "--solver", "nope"], "installed solvers are"),
                                      (["simulate", "--horizon", "0"], "argument --horizon/-N: must be an integer >= 1"),
                                      (["simulate", "--ts", "-1"], "argument --ts")])
def test_cli_reports_bad_input_cleanly(argv, msg, capsys, tmp_path):
    """One line naming the option and its range, exit code 2 (the range checks are argparse types, whose
    errors exit through SystemExit; others return 2 from main)."""
    try:
        code = main(argv + ["--out", str(tmp_path), "--no-progress"])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and msg in err and "Traceback" not in err


def test_all_finite_small_and_large_arrays():
    """all_finite (the step's input checks) finds a NaN or an infinity anywhere, below and above SMALL."""
    from ltvmpc.validation import SMALL, all_finite
    for n in (1, 7, SMALL, SMALL + 1, 500):
        a = np.linspace(-1e300, 1e300, n)
        assert all_finite(a) and all_finite(a.reshape(-1, 1))
        for bad in (np.nan, np.inf, -np.inf):
            b = a.copy()
            b[n // 2] = bad
            assert not all_finite(b)
