import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

CASE1_Q = np.diag([0.5, 0.04])
CASE1_R = np.diag([0.1, 0.2, 0.2])
REQUIRED_SOLVERS = ("osqp", "clarabel", "piqp", "proxsuite")


def _product_budget():
    from ltvmpc.solvers import base
    return base.DEFAULT_BUDGET_SAMPLES


#: the default time budget in sample times as the package defines it (before the fixture below turns it off)
PRODUCT_BUDGET_SAMPLES = _product_budget()


@pytest.fixture(autouse=True)
def no_wall_clock_budget(monkeypatch):
    """Controllers built in a test get no default time budget (DEFAULT_BUDGET_SAMPLES sample times of wall
    clock per solve): a solve that converges given time must not fall back because the machine is slow or
    busy (on a loaded machine OSQP's retry chain overran the budget on 9 cart-pole steps instead of 1).
    tests/test_budget.py tests the budget itself and puts the default back."""
    from ltvmpc.solvers import base
    monkeypatch.setattr(base, "DEFAULT_BUDGET_SAMPLES", None)


@pytest.fixture
def uam():
    from ltvmpc.uam import UAMPipeModel
    return UAMPipeModel()


def step_qp(controller, x, D, warm_steps: int = 0):
    """The QP the controller solves at state ``x`` after ``warm_steps`` previous steps from ``x``."""
    for _ in range(warm_steps):
        controller.step(x, D)
    return controller.next_qp(x, D)
