"""The paper's UAM case is its own package (issue 35, layout): the core never loads it, the generic summary
and figure describe any model, and the former import paths still work with a DeprecationWarning."""

import ast
import copy
import importlib
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
#: modules of the UAM case, at their new and (deprecated) old paths
UAM_MODULES = ("ltvmpc.uam", "ltvmpc.wind", "ltvmpc.models.uam_pipe", "ltvmpc.campaign", "ltvmpc.compare")
#: the deprecated shims (importing one warns and loads ltvmpc.uam) and the console entry point
NOT_CORE = {"ltvmpc.wind", "ltvmpc.models.uam_pipe", "ltvmpc.campaign", "ltvmpc.compare", "ltvmpc.__main__"}

_CHECK = """
import importlib, json, pathlib, sys
import ltvmpc
from ltvmpc import LTVMPC
loaded = {}
def uam():
    return sorted(m for m in sys.modules if m.startswith(%(uam)r))
loaded["import ltvmpc; from ltvmpc import LTVMPC"] = uam()
import ltvmpc.simulation, ltvmpc.plotting, ltvmpc.result
loaded["import ltvmpc.simulation, ltvmpc.plotting, ltvmpc.result"] = uam()
skipped = []
root = pathlib.Path(ltvmpc.__file__).parent
for path in sorted(root.rglob("*.py")):  # (not pkgutil.walk_packages: it imports every package, uam too)
    name = ".".join(("ltvmpc",) + path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
    if name == "ltvmpc.uam" or name.startswith("ltvmpc.uam.") or name in %(not_core)r:
        continue
    try:
        importlib.import_module(name)
    except ModuleNotFoundError as exc:  # an optional solver package that is not installed here
        if (exc.name or "").startswith("ltvmpc"):
            raise
        skipped.append(name)
loaded["every core module"] = uam()
print(json.dumps({"loaded": loaded, "skipped": skipped}))
"""


def test_the_core_loads_nothing_of_the_uam_case():
    """``import ltvmpc``, ``from ltvmpc import LTVMPC``, the simulation, result and plotting modules and then
    every module of the core (the CLI included: it imports the case inside its UAM commands only) leave
    ``ltvmpc.uam`` and the former UAM modules out of ``sys.modules`` (before the move, ``from ltvmpc import
    LTVMPC`` loaded ``ltvmpc.models.uam_pipe``)."""
    code = _CHECK % {"uam": UAM_MODULES, "not_core": NOT_CORE}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    report = json.loads(out.stdout.strip().splitlines()[-1])
    for step, modules in report["loaded"].items():
        assert modules == [], f"{step} loaded {modules}"
    assert "ltvmpc.cli" not in report["skipped"] and "ltvmpc.controller" not in report["skipped"]


def _uam_imports(tree: ast.AST) -> list[ast.stmt]:
    """The import statements of ``tree`` that name the UAM case (a module path or an imported name)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            names = [node.module or ""] + [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        if any(part in {"uam", "uam_pipe", "wind", "campaign", "compare"}
               for n in names for part in n.split(".")):
            found.append(node)
    return found


def test_no_core_source_imports_the_uam_case_even_lazily():
    """No import statement of the core names the case, not even inside a function; the CLIs (``ltvmpc`` and
    ``ltvmpc export``) import it inside their UAM command handlers only. (The deprecated names resolve
    through :func:`ltvmpc.deprecation.moved` on access, which no core code does.)"""
    pkg = ROOT / "ltvmpc"
    handlers_only = {pkg / "cli.py", pkg / "export" / "cli.py"}
    shims = {pkg / "wind.py", pkg / "campaign.py", pkg / "compare.py", pkg / "models" / "uam_pipe.py"}
    for path in sorted(pkg.rglob("*.py")):
        if path.is_relative_to(pkg / "uam") or path in shims:
            continue
        tree = ast.parse(path.read_text(), str(path))
        found = _uam_imports(tree)
        if path not in handlers_only:
            assert not found, f"{path.relative_to(ROOT)}:{found[0].lineno} imports the UAM case" if found else ""
            continue
        funcs = [f for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)]
        for node in found:
            owner = [f.name for f in funcs if f.lineno <= node.lineno <= (f.end_lineno or f.lineno)]
            assert owner and owner[-1].startswith(("_cmd_", "run_export")), \
                f"{path.relative_to(ROOT)}:{node.lineno} imports the UAM case outside a command handler ({owner})"


@pytest.mark.parametrize("old, name", [("ltvmpc", "UAMPipeModel"), ("ltvmpc", "UAMParams"), ("ltvmpc", "Wind"),
                                       ("ltvmpc", "WindParams"), ("ltvmpc.models", "UAMPipeModel"),
                                       ("ltvmpc.models", "UAMParams"), ("ltvmpc.simulation", "run_uam"),
                                       ("ltvmpc.simulation", "uam_controller"),
                                       ("ltvmpc.simulation", "CASE_WEIGHTS"),
                                       ("ltvmpc.result", "SETTLE_BAND_DEG")])
def test_a_moved_name_still_resolves_with_a_deprecation_warning(old, name):
    import ltvmpc.uam
    module = importlib.import_module(old)
    expected = rf"{old}\.{name} moved to ltvmpc\.uam\.{name}.*from ltvmpc\.uam import {name}"
    with pytest.warns(DeprecationWarning, match=expected):
        value = getattr(module, name)
    assert value is getattr(ltvmpc.uam, name)


def test_from_ltvmpc_import_name_warns_at_the_importing_line():
    with pytest.warns(DeprecationWarning, match="ltvmpc.UAMPipeModel moved") as rec:
        from ltvmpc import UAMPipeModel  # noqa: F401
    assert rec[0].filename == __file__


@pytest.mark.parametrize("old, new", [("ltvmpc.wind", "ltvmpc.uam.wind"),
                                      ("ltvmpc.models.uam_pipe", "ltvmpc.uam.model"),
                                      ("ltvmpc.campaign", "ltvmpc.uam.campaign"),
                                      ("ltvmpc.compare", "ltvmpc.uam.compare")])
def test_an_old_module_path_warns_and_reexports(old, new, monkeypatch):
    monkeypatch.delitem(sys.modules, old, raising=False)
    with pytest.warns(DeprecationWarning, match=rf"{old} moved to {new}"):
        mod = importlib.import_module(old)
    newmod = importlib.import_module(new)
    assert mod.__all__ and all(getattr(mod, n) is getattr(newmod, n) for n in mod.__all__)


def test_the_public_names_and_a_star_import_stay_silent():
    """``from ltvmpc import *`` and ``dir(ltvmpc)`` no longer list the moved names, so neither warns; an
    unknown name is still an AttributeError."""
    import ltvmpc
    import ltvmpc.models
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        exec("from ltvmpc import *", {})
        exec("from ltvmpc.models import *", {})
    assert "UAMPipeModel" not in dir(ltvmpc) and "Wind" not in ltvmpc.__all__
    for module in (ltvmpc, ltvmpc.models, importlib.import_module("ltvmpc.simulation")):
        with pytest.raises(AttributeError, match="no_such_name"):
            getattr(module, "no_such_name")


# ------------------------------------------------------------------ the generic summary and figure
@pytest.fixture(scope="module")
def cartpole_run():
    import cartpole
    return cartpole.run("piqp", phi0=0.2, duration=0.5)


def test_generic_summary_names_tracking_error_and_violations(cartpole_run):
    """The summary of a cart-pole run describes tracking and constraints in the model's own names, and has
    nothing of the UAM (before the move it was the tilt summary: ``final_tilt_deg``, ``stabilised``)."""
    res = cartpole_run
    s = res.summary()
    json.dumps(s)  # JSON as it is (no NaN-only values where a reference was missing)
    assert s["model"] == res.metadata["model"] and s["solver"] == "piqp" and s["steps"] == res.t.size
    assert s["tracking_rms"] == pytest.approx(res.tracking_rms())
    assert s["final_error"] == pytest.approx(res.final_error())
    assert set(s["tracking_rms_per_state"]) == set(res.state_names)
    v = s["violations"]
    assert set(v) == {"hard", "state_bounds", "input_bounds", "margins"}
    assert set(v["state_bounds"]) == {"p", "phi"}  # the bounded states, by name
    assert v["state_bounds"]["p"]["soft"] == bool(res.bounds["x_soft"][0])
    assert set(v["input_bounds"]) == {"F"} and v["input_bounds"]["F"] == {"max": 0.0, "steps": 0}
    assert s["max_hard_violation"] == v["hard"]["max"] == float(res.hard_violation.max())
    assert s["solver_failures"] == sum(bool(f) for f in res.fallback)
    assert set(s["step_time_ms"]) == {"median", "p99", "max"}
    assert not {"final_tilt_deg", "stabilised", "settling_time_s", "left_state_set"} & set(s)


def test_generic_violations_measure_the_excess_on_the_plant(cartpole_run):
    res = copy.deepcopy(cartpole_run)
    ub = res.bounds["x_ub"]
    res.x[3, 0] = ub[0] + 0.25   # one state past its upper bound by 0.25
    res.x[5, 0] = ub[0] + 0.125
    res.u[2, 0] = res.bounds["u_lb"][0] - 1.5  # one input below its box by 1.5
    v = res.violations()
    assert v["state_bounds"]["p"]["max"] == pytest.approx(0.25) and v["state_bounds"]["p"]["steps"] == 2
    assert v["input_bounds"]["F"] == {"max": pytest.approx(1.5), "steps": 1}
    assert v["state_bounds"]["phi"]["steps"] == 0


def test_generic_figure_has_tracking_inputs_violations_and_step_times(cartpole_run, tmp_path):
    """``res.plot`` draws the generic figure (before the move it was the ten-panel UAM figure): one labelled
    panel per state and input, then the violations and the step times with the fallback steps marked."""
    from ltvmpc.plotting import figure_result
    res = copy.deepcopy(cartpole_run)
    res.fallback[2] = "solver: injected"
    fig = figure_result(res, units={"p": "m", "F": "N"})
    ax = fig.axes
    nx, nu = res.x.shape[1], res.u.shape[1]
    assert len(ax) == nx + nu + 2
    assert [a.get_ylabel() for a in ax] == ["p (m)", *res.state_names[1:], "F (N)", "violation", "step time (ms)"]
    assert "reference" in ax[0].get_legend_handles_labels()[1]  # the tracking panel: state and reference
    assert "hard bound" in ax[nx].get_legend_handles_labels()[1]  # the input panel: its box
    assert "hard constraints" in ax[-2].get_legend_handles_labels()[1]
    assert "fallback (1 steps)" in ax[-1].get_legend_handles_labels()[1]
    assert ax[-1].get_xlabel() == "t (s)"
    png = res.plot(tmp_path / "run.png")
    import matplotlib.image
    img = matplotlib.image.imread(png)
    assert img.shape[:2] == (round((1.7 * (nx + nu + 2) + 0.8) * 100), 800) and img[..., :3].std() > 0.05


def test_uam_runs_keep_the_papers_summary_and_figure():
    """What ``run_uam`` returns summarises and draws as the paper does (the CLI's JSON and PNG); the same
    log as a plain SimulationResult gets the generic summary."""
    from ltvmpc.result import SimulationResult
    from ltvmpc.uam import UAMResult, run_uam, uam_controller, uam_scenario, uam_summary
    from ltvmpc.uam.figures import figure_uam
    res = run_uam(uam_controller(1, solver="piqp"), uam_scenario(1, duration=0.3))
    assert isinstance(res, UAMResult)
    s = res.summary()
    assert s == uam_summary(res) and s["case"] == 1 and "final_tilt_deg" in s and "violations" not in s
    assert s["final_tilt_deg"] == pytest.approx(res.final_tilt_deg())
    assert len(figure_uam(res).axes) == 10
    plain = SimulationResult(**{k: getattr(res, k) for k in SimulationResult.__dataclass_fields__})
    assert "violations" in plain.summary() and "final_tilt_deg" not in plain.summary()

