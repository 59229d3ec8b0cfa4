"""Figures explain themselves (labels, limits, band, legends, difference panel) and the CLI's text is clean.

Figures are checked through matplotlib's figure objects (``figure_uam``, ``figure_tracking``), not through
the size of a PNG.
"""

import copy
import json
import re

import numpy as np
import pytest

from ltvmpc.cli import main
from ltvmpc.plotting import figure_tracking
from ltvmpc.uam import run_uam, uam_controller, uam_scenario
from ltvmpc.uam.figures import figure_uam


@pytest.fixture(scope="module")
def run2():
    return run_uam(uam_controller(2, solver="piqp"), uam_scenario(2, duration=0.6), progress=False,
                   metadata={"solver": "piqp"})


def _hlines(ax):
    """y values of the horizontal lines drawn on ``ax`` (axhline: constant y over the axes' x range)."""
    ys = []
    for line in ax.get_lines():
        y = np.asarray(line.get_ydata(), float)
        if y.size == 2 and y[0] == y[1] and list(line.get_xdata()) == [0, 1]:
            ys.append(float(y[0]))
    return ys


def test_uam_figure_labels_limits_band_and_legends(run2):
    fig = figure_uam(run2)
    ax = fig.axes
    assert len(ax) == 10
    units = ["(deg)", "(deg/s)", "(N)", "(N)", "(N m)", "(N)", "(N m)", "(N)", "(ms)"]
    for a, unit in zip(ax, units):
        assert unit in a.get_ylabel(), (a.get_title(loc="left"), a.get_ylabel())
    # tilt panel: the reference 0, the state set +-30 deg and the +-0.3 deg settling band
    assert {0.0, 30.0, -30.0} <= {round(y, 9) for y in _hlines(ax[0])}
    band = [p for p in ax[0].patches if "settling band" in (p.get_label() or "")]
    assert len(band) == 1
    y = band[0].get_path().transformed(band[0].get_patch_transform()).vertices[:, 1]
    assert y.min() == pytest.approx(-0.3) and y.max() == pytest.approx(0.3)
    # thrust bounds drawn; the wheel-torque bounds (+-200 N m) would squash the data and are named instead
    assert sorted(_hlines(ax[5])) == [-10.0, 10.0]
    assert _hlines(ax[6]) == [] and "off scale" in ax[6].get_title(loc="left")
    assert 0.0 in _hlines(ax[2]) and 0.0 in _hlines(ax[3]) and 0.0 in _hlines(ax[4])  # constraint limits
    assert 1e3 * run2.ts in _hlines(ax[8])  # the sample time on the step-time panel
    # one run: only the tilt panel explains its extra lines; no solver legend elsewhere
    assert [a for a in ax if a.get_legend() is not None] == [ax[0]]


def test_overlay_figure_has_a_difference_panel_and_names_the_runs(run2):
    other = copy.deepcopy(run2)
    other.x = other.x + np.deg2rad(0.5)
    other.u = other.u - 0.25
    fig = figure_uam(run2, others={"NMPC (IPOPT)": other})
    ax = fig.axes
    assert len(ax) == 12
    dtheta = ax[10].get_lines()[0].get_ydata()
    np.testing.assert_allclose(dtheta, -0.5, atol=1e-9)  # first run minus the other, in deg
    np.testing.assert_allclose(ax[11].get_lines()[0].get_ydata(), 0.25, atol=1e-12)
    assert "NMPC (IPOPT)" in ax[10].get_title(loc="left")
    labels = ax[1].get_legend_handles_labels()[1]
    assert labels == ["piqp", "NMPC (IPOPT)"]


def test_tracking_figure_draws_references_bounds_and_units():
    import cartpole
    res = cartpole.run("piqp", phi0=0.2, duration=0.5)
    model = cartpole.CartPole()
    fig = figure_tracking(res, units={"p": "m", "F": "N"})
    ax = fig.axes
    assert len(ax) == model.nx + model.nu
    assert ax[0].get_ylabel() == "p (m)" and ax[-1].get_ylabel() == "F (N)"
    for i in range(model.nx):
        expected = [v for v in (model.x_lb[i], model.x_ub[i]) if np.isfinite(v)]
        assert sorted(_hlines(ax[i])) == sorted(expected)
    assert "reference" in ax[0].get_legend_handles_labels()[1]


def test_tracking_figure_tells_soft_bounds_from_hard_ones():
    """Soft state bounds (which the controller may exceed at a penalty) were drawn and labelled like the hard
    ones; now they are orange dash-dotted 'soft bound', the hard ones and the inputs' red dotted 'hard
    bound'."""
    import cartpole
    from ltvmpc.plotting import LIMIT, SOFT_LIMIT
    res = cartpole.run("piqp", phi0=0.2, duration=0.3)
    soft = res.bounds["x_soft"]
    assert soft.dtype == bool and soft.shape == (4,)
    ax = figure_tracking(res).axes
    for i in (0, 2):  # p and phi: the bounded states
        want = "soft bound" if soft[i] else "hard bound"
        assert want in ax[i].get_legend_handles_labels()[1]
        style = SOFT_LIMIT if soft[i] else LIMIT
        assert all(ln.get_linestyle() == style["ls"] for ln in ax[i].get_lines() if ln.get_label() == want)
    assert "hard bound" in ax[-1].get_legend_handles_labels()[1]  # the input box
    res.bounds["x_soft"] = ~soft  # the same run, its bounds the other kind: labelled the other way
    assert ("hard bound" if soft[0] else "soft bound") in figure_tracking(res).axes[0].get_legend_handles_labels()[1]


def test_compare_names_its_outputs_after_case_and_solver(tmp_path):
    assert main(["compare", "--solver", "piqp", "--case", "1", "--duration", "0.3", "--timing-repeats", "1",
                 "--out", str(tmp_path), "--no-progress"]) == 0
    s = json.loads((tmp_path / "compare_case1_piqp.json").read_text())
    assert s["solver"] == "piqp" and s["case"] == 1
    import matplotlib.image
    img = matplotlib.image.imread(tmp_path / "compare_case1_piqp.png")
    # the overlay figure with its difference row: 12 x 14.6 in at 110 dpi
    assert img.shape[:2] == (round(14.6 * 110), 12 * 110)
    assert img[..., :3].std() > 0.05  # drawn, not blank


def test_a_run_that_leaves_the_state_set_is_not_stabilised(tmp_path, capsys):
    j = tmp_path / "s.json"
    assert main(["simulate", "--case", "1", "--theta0", "30", "--mass-factor", "1.5", "--duration", "0.5",
                 "--no-progress", "--json", str(j), "--out", str(tmp_path)]) == 0
    s = json.loads(j.read_text())
    assert s["stabilised"] is False and s["left_state_set"]["tilt_deg"] > 30.0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "NOT STABILISED" in ln]
    assert len(lines) == 1 and "left the state set" in lines[0]


def test_a_settled_run_is_stabilised(tmp_path, capsys):
    j = tmp_path / "s.json"
    assert main(["simulate", "--case", "1", "--duration", "3", "--no-progress", "--json", str(j),
                 "--out", str(tmp_path)]) == 0
    s = json.loads(j.read_text())
    assert s["stabilised"] is True and s["left_state_set"] is None and s["final_tilt_deg"] < 0.3
    assert "NOT STABILISED" not in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["simulate"], ["compare"], ["campaign"], ["solvers"]])
def test_help_has_no_format_escapes_or_doubled_defaults(argv, capsys):
    with pytest.raises(SystemExit):
        main(argv + ["--help"])
    text = re.sub(r"\s+", " ", capsys.readouterr().out)
    assert "%%" not in text
    assert not re.search(r"\(default:[^)]*\)\s*\(default:", text)
    assert "README" not in text


def test_bench_help_has_no_doubled_defaults(capsys):
    from solvers_bench.__main__ import main as bench_main
    for argv in (["--help"], ["speed", "--help"]):
        with pytest.raises(SystemExit):
            bench_main(argv)
        text = re.sub(r"\s+", " ", capsys.readouterr().out)
        assert not re.search(r"\(default:[^)]*\)\s*\(default:", text) and "%%" not in text


def test_a_solver_of_the_solvers_extra_names_the_extra():
    from ltvmpc import SolverNotFoundError, available_backends, get_backend
    from ltvmpc.solvers import EXTRA_SOLVERS
    missing = [s for s in EXTRA_SOLVERS if s not in available_backends()]
    if not missing:
        pytest.skip("every solver of the solvers extra is installed here")
    with pytest.raises(SolverNotFoundError, match=re.escape('pip install "ltvmpc[solvers]"')):
        get_backend(missing[0])
