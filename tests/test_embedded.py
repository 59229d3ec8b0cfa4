"""The exported C on an embedded target (issue 34): cross-compiled for a Cortex-M4F and run on QEMU's
mps2-an386. Skipped, with the reason, where the cross tools or QEMU are missing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))

from solvers_bench import embedded  # noqa: E402

CROSS = embedded.cross_unavailable()
QEMU = embedded.qemu_unavailable()


def _float_export(tmp_path):
    import linear_model

    from ltvmpc.export import export_c
    ctrl = linear_model.make_controller(solver="riccati")
    folder = export_c(ctrl, tmp_path / "lin", name="lin", precision="float", test_steps=20)
    nus = json.loads((folder / "ltvmpc_export.json").read_text())["nu_solver"]
    return ctrl, folder, nus


@pytest.mark.skipif(CROSS is not None, reason=f"cross-compilation unavailable: {CROSS}")
def test_cross_compiles_strict_for_cortex_m4f(tmp_path):
    ctrl, folder, nus = _float_export(tmp_path)
    b = embedded.cross_build(folder, "lin", ctrl.model.nx, nus)
    assert b["library"]["text"] > 0 and b["workspace_bytes"] > 0
    assert Path(b["elf"]).is_file()


@pytest.mark.skipif(QEMU is not None, reason=f"emulation unavailable: {QEMU}")
def test_float_build_on_emulated_cortex_m4_agrees_with_python(tmp_path):
    ctrl, folder, nus = _float_export(tmp_path)
    b = embedded.cross_build(folder, "lin", ctrl.model.nx, nus)
    r = embedded.emulate(b["elf"])
    assert r["steps"] == 20
    assert r["max_rel_error_vs_double"] <= 1e-3
    assert r["instructions_per_step_mean"] > 0


@pytest.mark.skipif(QEMU is not None, reason=f"emulation unavailable: {QEMU}")
def test_instruction_count_is_calibrated(tmp_path):
    assert embedded.calibrate(tmp_path)["measured"] == pytest.approx(2_000_000, abs=2 * 1e9 / embedded.SYSTICK_HZ)  # (two ticks)
