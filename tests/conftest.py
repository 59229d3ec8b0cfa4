import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

CASE1_Q = np.diag([0.5, 0.04])
CASE1_R = np.diag([0.1, 0.2, 0.2])
REQUIRED_SOLVERS = ("osqp", "clarabel", "piqp", "proxsuite")


@pytest.fixture
def uam():
    from ltvmpc import UAMPipeModel
    return UAMPipeModel()


def step_qp(controller, x, D, warm_steps: int = 0):
    """The QP the controller solves at state ``x`` after ``warm_steps`` previous steps from ``x``."""
    for _ in range(warm_steps):
        controller.step(x, D)
    return controller.next_qp(x, D)
