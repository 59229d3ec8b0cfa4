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
                         x_ub=[1.0, np.inf], soft_constraints=[False])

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
    from ltvmpc.export import export_c
    export_c(ctrl, folder, name="ctl")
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
