"""examples/riccati_checks.py, the script behind the solver page's riccati figures, runs to the end."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_riccati_checks_runs_and_the_default_start_never_fails():
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "riccati_checks.py")], capture_output=True,
                         text=True, cwd=ROOT, timeout=1200)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    default = next(line for line in lines if line.strip().startswith("default start "))
    assert "failures 0 of" in default
    assert any(line.strip().startswith("N = 100") and "Backend.violation" in line for line in lines)
