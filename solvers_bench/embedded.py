"""``python -m solvers_bench embedded``: the exported C controller on an embedded target, checked for real.

For the UAM case 2 preset (N = 7) and the cart-pole example (N = 20), both with ``solver="riccati"``:

1. **Sizes.** The float export (:func:`ltvmpc.export.export_c`) cross-compiled for an ARM Cortex-M4F
   (``arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os``, the folder's strict
   C99 flags): the library's ``.text``, ``.data`` and ``.bss`` (``arm-none-eabi-size``), and the workspace
   (a static ``NAME_workspace``'s ``.bss``).
2. **Emulation.** The float build's test vectors replayed on an emulated Cortex-M4 board (QEMU's
   ``mps2-an386``, semihosting for the output, ``-icount shift=0``: one instruction per nanosecond of the
   virtual clock): the largest ``|u - u_double| / (1 + |u_double|)`` against the inputs recorded from the
   double Python controller, and instructions per step from that clock read through SysTick (25 MHz: a
   resolution of 40 instructions).
3. **Float in closed loop.** The float build on the host (:func:`float_closed_loop`): its fallback steps,
   its inputs against its double build's on the same states, the hard rows on the plant.
4. **Host timing.** The exported double build's step (a host harness calling ``NAME_step`` on the recorded
   states, ``clock_gettime``) against the Python controller's one-call step (``LTVMPC.step``, the native
   step) on the same states, in the same run.

Every tool's version is recorded. Without the cross tools or QEMU the parts that need them are reported as
skipped with the reason (tests skip likewise).
"""

from __future__ import annotations

import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Os")
STRICT = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
QEMU_MACHINE = "mps2-an386"
SYSTICK_HZ = 25e6  # mps2-an386's SYSCLK, which clocks SysTick (CLKSOURCE = processor clock)

_LINKER = """MEMORY { FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 4M }
ENTRY(Reset_Handler)
SECTIONS {
  .text : { KEEP(*(.isr_vector)) *(.text*) KEEP(*(.init)) KEEP(*(.fini)) *(.rodata*) . = ALIGN(4); } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  .preinit_array : { PROVIDE_HIDDEN(__preinit_array_start = .); KEEP(*(.preinit_array*));
                     PROVIDE_HIDDEN(__preinit_array_end = .); } > FLASH
  .init_array : { PROVIDE_HIDDEN(__init_array_start = .); KEEP(*(SORT(.init_array.*))); KEEP(*(.init_array*));
                  PROVIDE_HIDDEN(__init_array_end = .); } > FLASH
  .fini_array : { PROVIDE_HIDDEN(__fini_array_start = .); KEEP(*(SORT(.fini_array.*))); KEEP(*(.fini_array*));
                  PROVIDE_HIDDEN(__fini_array_end = .); } > FLASH
  .data : { *(.data*) . = ALIGN(8); } > RAM
  .bss : { __bss_start__ = .; *(.bss*) *(COMMON) . = ALIGN(8); __bss_end__ = .; } > RAM
  end = .; __end__ = .;
  __stack = ORIGIN(RAM) + LENGTH(RAM);
  __stack_top = __stack;
}
"""

_STARTUP = """/* the board's vector table and reset: the FPU enabled, then newlib's crt0 (semihosting) */
extern void _start(void);
extern char __stack_top[];
void Reset_Handler(void) {
    *(volatile unsigned long *)0xE000ED88UL |= 0xFUL << 20;  /* CPACR: CP10, CP11 full access */
    __asm volatile("dsb\\n isb");
    _start();
    for (;;) {}
}
static void Default_Handler(void) { for (;;) {} }
__attribute__((section(".isr_vector"), used)) static void *const vectors[16] = {
    __stack_top, (void *)Reset_Handler, (void *)Default_Handler, (void *)Default_Handler,
    (void *)Default_Handler, (void *)Default_Handler, (void *)Default_Handler, 0, 0, 0, 0,
    (void *)Default_Handler, (void *)Default_Handler, 0, (void *)Default_Handler, (void *)Default_Handler};
"""

_RUNNER = """/* replays the float build's test vectors on the board, with SysTick ticks per step */
#include <math.h>
#include <stdio.h>
#include "@P@.h"
extern const int @P@_tv_steps;
extern const double @P@_tv_x[], @P@_tv_d[], @P@_tv_x_ref[], @P@_tv_u_ref[], @P@_tv_u[];
extern const int @P@_tv_null[];
static @P@_workspace w;
#define SYST_CSR (*(volatile unsigned long *)0xE000E010UL)
#define SYST_RVR (*(volatile unsigned long *)0xE000E014UL)
#define SYST_CVR (*(volatile unsigned long *)0xE000E018UL)
int main(void) {
    @P@_real x[@U@_NX], d[@U@_N * @U@_ND], xr[(@U@_N + 1) * @U@_NX], ur[@U@_N * @U@_NU], u[@U@_NU];
    @P@_info info;
    double worst = 0.0, ticks = 0.0, tmax = 0.0;
    int t, i, fallbacks = 0;
    SYST_RVR = 0xFFFFFFUL; SYST_CVR = 0; SYST_CSR = 5UL;
    @P@_init(&w);
    for (t = 0; t < @P@_tv_steps; ++t) {
        unsigned long a, b;
        double dt;
        for (i = 0; i < @U@_NX; ++i) x[i] = (@P@_real)@P@_tv_x[t * @U@_NX + i];
        for (i = 0; i < @U@_N * @U@_ND; ++i) d[i] = (@P@_real)@P@_tv_d[t * @U@_N * @U@_ND + i];
        for (i = 0; i < (@U@_N + 1) * @U@_NX; ++i) xr[i] = (@P@_real)@P@_tv_x_ref[t * (@U@_N + 1) * @U@_NX + i];
        for (i = 0; i < @U@_N * @U@_NU; ++i) ur[i] = (@P@_real)@P@_tv_u_ref[t * @U@_N * @U@_NU + i];
        a = SYST_CVR;
        @P@_step(&w, x, d, xr, ur, u, &info);
        b = SYST_CVR;
        dt = (double)((a - b) & 0xFFFFFFUL);  /* (counts down; one wrap at most per step) */
        ticks += dt;
        if (dt > tmax) tmax = dt;
        fallbacks += info.fallback != 0;
        for (i = 0; i < @U@_NU; ++i) {
            const double r = @P@_tv_u[t * @U@_NU + i], e = fabs((double)u[i] - r) / (1.0 + fabs(r));
            if (e > worst || e != e) worst = e;
        }
    }
    printf("RESULT steps=%d worst=%.6e fallbacks=%d ticks_mean=%.1f ticks_max=%.1f workspace=%lu\\n",
           @P@_tv_steps, worst, fallbacks, ticks / @P@_tv_steps, tmax, @P@_workspace_size());
    return 0;
}
"""

_HOST_TIMER = """/* host timing of the exported step on the recorded states (POSIX clock; not part of the library) */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <time.h>
#include "@P@.h"
extern const int @P@_tv_steps;
extern const double @P@_tv_x[], @P@_tv_d[], @P@_tv_x_ref[], @P@_tv_u_ref[], @P@_tv_u[];
extern const int @P@_tv_null[];
static @P@_workspace w;
static double now(void) { struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts); return ts.tv_sec + 1e-9 * ts.tv_nsec; }
int main(void) {
    @P@_real u[@U@_NU];
    @P@_info info;
    int rep, t;
    for (rep = 0; rep < @REPS@; ++rep) {
        @P@_init(&w);
        for (t = 0; t < @P@_tv_steps; ++t) {
            const double t0 = now();
            @P@_step(&w, @P@_tv_x + t * @U@_NX, @P@_tv_d + t * @U@_N * @U@_ND,
                     @P@_tv_null[t] ? 0 : @P@_tv_x_ref + t * (@U@_N + 1) * @U@_NX,
                     @P@_tv_null[t] ? 0 : @P@_tv_u_ref + t * @U@_N * @U@_NU, u, &info);
            printf("%.9e\\n", now() - t0);
        }
    }
    return 0;
}
"""


_CALIBRATION = """/* 2 000 000 instructions (a two-instruction loop), timed by SysTick as the runner times a step */
#include <stdio.h>
int main(void) {
    unsigned long a, b, n = 1000000UL;
    *(volatile unsigned long *)0xE000E014UL = 0xFFFFFFUL;
    *(volatile unsigned long *)0xE000E018UL = 0;
    *(volatile unsigned long *)0xE000E010UL = 5UL;
    a = *(volatile unsigned long *)0xE000E018UL;
    __asm volatile("1: subs %0, %0, #1\\n bne 1b" : "+r"(n));
    b = *(volatile unsigned long *)0xE000E018UL;
    printf("RESULT steps=1 worst=0 fallbacks=0 ticks_mean=%lu ticks_max=0 workspace=0\\n", (a - b) & 0xFFFFFFUL);
    return 0;
}
"""


def calibrate(workdir: Path) -> dict[str, Any]:
    """The instruction count's check: a loop of exactly 2 000 000 instructions measured as the runner
    measures a step (it must read 2 000 000 at the stated resolution)."""
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "board.ld").write_text(_LINKER)
    (workdir / "startup.c").write_text(_STARTUP)
    (workdir / "cal.c").write_text(_CALIBRATION)
    elf = workdir / "cal.elf"
    _run(["arm-none-eabi-gcc", *ARM_FLAGS, "--specs=rdimon.specs", "-T", str(workdir / "board.ld"),
          str(workdir / "startup.c"), str(workdir / "cal.c"), "-o", str(elf)], workdir)
    got = emulate(str(elf))["instructions_per_step_mean"]
    return {"loop_instructions": 2_000_000, "measured": got}


def _version(cmd: list[str]) -> str | None:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    line = (r.stdout or r.stderr).strip().splitlines()
    return line[0] if line else None


def tools() -> dict[str, Any]:
    """The tools this benchmark uses and their versions (None: not found)."""
    from ltvmpc.native import c_compiler
    cc = c_compiler()
    return {"host_cc": None if cc is None else _version([cc, "--version"]),
            "arm_none_eabi_gcc": _version(["arm-none-eabi-gcc", "--version"]) if shutil.which("arm-none-eabi-gcc")
            else None,
            "arm_none_eabi_size": _version(["arm-none-eabi-size", "--version"]) if shutil.which("arm-none-eabi-size")
            else None,
            "qemu_system_arm": _version(["qemu-system-arm", "--version"]) if shutil.which("qemu-system-arm") else None,
            "python": sys.version.split()[0], "platform": platform.platform(), "machine": platform.machine()}


def cross_unavailable() -> str | None:
    """Why the cross-compilation cannot run here (a missing tool), or None."""
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-size"):
        if shutil.which(tool) is None:
            return f"{tool} not found (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"
    return None


def qemu_unavailable() -> str | None:
    """Why the emulation cannot run here, or None."""
    why = cross_unavailable()
    if why is not None:
        return why
    if shutil.which("qemu-system-arm") is None:
        return "qemu-system-arm not found (Debian: apt-get install qemu-system-arm)"
    return None


def _run(cmd: list[str], cwd: Path, timeout: float = 600) -> str:
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        from ltvmpc.exceptions import ConfigurationError
        raise ConfigurationError(f"{' '.join(cmd[:3])} ... failed:\n{(r.stderr or r.stdout).strip()[:3000]}")
    return r.stdout


def _lib_sources(folder: Path, name: str) -> list[str]:
    from ltvmpc.export.package import sources
    return sources(name, (folder / f"{name}_model.c").is_file())


def _sizes_line(text: str) -> dict[str, int]:
    """``arm-none-eabi-size -t`` output's TOTALS line as text/data/bss."""
    for line in text.splitlines():
        if "TOTALS" in line:
            t, d, b = (int(v) for v in line.split()[:3])
            return {"text": t, "data": d, "bss": b}
    raise ValueError("no TOTALS line in arm-none-eabi-size's output")


def cross_build(folder: Path, name: str, nx: int, nu_solver: int) -> dict[str, Any]:
    """Cross-compile the export in ``folder`` for the Cortex-M4F: library sizes, the workspace's bytes and the
    board image ``test_board.elf`` (for :func:`emulate`)."""
    folder = folder.resolve()
    out = folder / "_m4"
    out.mkdir(exist_ok=True)
    objs = []
    for src in _lib_sources(folder, name):
        extra = [f"-DNX={nx}", f"-DNU={nu_solver}"] if src.endswith("_solver.c") else []
        obj = out / (src[:-2] + ".o")
        _run(["arm-none-eabi-gcc", *ARM_FLAGS, *STRICT, "-ffunction-sections", "-fdata-sections", *extra, "-c",
              str(folder / src), "-o", str(obj)], folder)
        objs.append(str(obj))
    lib = _sizes_line(_run(["arm-none-eabi-size", "-t", *objs], folder))
    (out / "ws.c").write_text(f'#include "{name}.h"\n{name}_workspace ws;\n')
    _run(["arm-none-eabi-gcc", *ARM_FLAGS, *STRICT, "-I", str(folder), "-c", str(out / "ws.c"), "-o",
          str(out / "ws.o")], folder)
    ws = _sizes_line(_run(["arm-none-eabi-size", "-t", str(out / "ws.o")], folder))
    (out / "board.ld").write_text(_LINKER)
    (out / "startup.c").write_text(_STARTUP)
    (out / "runner.c").write_text(_RUNNER.replace("@P@", name).replace("@U@", name.upper()))
    elf = out / "test_board.elf"
    _run(["arm-none-eabi-gcc", *ARM_FLAGS, "-std=c99", "-I", str(folder), "--specs=rdimon.specs",
          "-Wl,--gc-sections", "-T", str(out / "board.ld"), str(out / "startup.c"), str(out / "runner.c"),
          str(folder / f"{name}_vectors.c"), *objs, "-lm", "-o", str(elf)], folder)
    return {"library": lib, "workspace_bytes": ws["bss"], "ram_bytes": lib["data"] + lib["bss"] + ws["bss"],
            "elf": str(elf)}


def emulate(elf: str, timeout: float = 600) -> dict[str, Any]:
    """Run the board image on QEMU's mps2-an386 with instruction counting; the runner's RESULT line."""
    cmd = ["qemu-system-arm", "-M", QEMU_MACHINE, "-cpu", "cortex-m4", "-nographic", "-monitor", "none",
           "-serial", "none", "-semihosting-config", "enable=on,target=native", "-icount", "shift=0",
           "-kernel", elf]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith("RESULT")), None)
    if line is None:
        from ltvmpc.exceptions import ConfigurationError
        raise ConfigurationError(f"QEMU run gave no RESULT line (exit {r.returncode}): {(r.stdout + r.stderr)[-2000:]}")
    vals = dict(kv.split("=") for kv in line.split()[1:])
    per_tick = 1e9 / SYSTICK_HZ  # instructions per SysTick tick at icount shift 0 (1 instruction = 1 ns)
    return {"steps": int(vals["steps"]), "max_rel_error_vs_double": float(vals["worst"]),
            "fallback_steps": int(vals["fallbacks"]),
            "instructions_per_step_mean": float(vals["ticks_mean"]) * per_tick,
            "instructions_per_step_max": float(vals["ticks_max"]) * per_tick,
            "instruction_resolution": per_tick, "workspace_bytes_on_board": int(vals["workspace"]),
            "qemu_wall_s": wall}


def _time_export(folder: Path, name: str, flags: list[str], reps: int) -> np.ndarray:
    """Seconds per step of the export in ``folder`` built with ``flags`` (the host harness, recorded calls)."""
    from ltvmpc.native import c_compiler
    cc = c_compiler()
    assert cc is not None
    _run(["make", "-C", str(folder), "clean"], folder)
    _run(["make", "-C", str(folder), f"lib{name}.a", f"CFLAGS={' '.join(flags)}"], folder)
    (folder / "host_timer.c").write_text(_HOST_TIMER.replace("@P@", name).replace("@U@", name.upper())
                                         .replace("@REPS@", str(reps)))
    exe = folder / "host_timer"
    _run([cc, *flags, "-o", str(exe), str(folder / "host_timer.c"),
          str(folder / f"{name}_vectors.c"), str(folder / f"lib{name}.a"), "-lm"], folder)
    return np.array([float(v) for v in _run([str(exe)], folder).split()])


def host_timing(ctrl: Any, folder: Path, name: str, vec_steps: int, reps: int = 20) -> dict[str, Any]:
    """Median seconds per step of the exported double build (host harness) and of the Python controller's
    one-call step on the same recorded states and calls (references left out where the recording left them
    out), in this run. The export is built as the Python controller's riccati library is (``-O3`` and the
    portable :func:`~ltvmpc.native.arch_flags`), and once more with :func:`~ltvmpc.native.host_flags` (the
    host CPU's instructions, which the shipped Makefile does not use)."""
    folder = folder.resolve()
    from ltvmpc.export.package import CFLAGS
    from ltvmpc.export.vectors import record_vectors
    from ltvmpc.native import arch_flags, host_flags
    flags = [*CFLAGS, "-O3", *arch_flags()]  # (as the Python controller's riccati library is built)
    flags_host = [*CFLAGS, "-O3", *host_flags()]
    c_times = _time_export(folder, name, flags, reps)
    c_host = _time_export(folder, name, flags_host, reps)
    vec = record_vectors(ctrl, vec_steps)
    py = []
    nd = ctrl.model.nd
    for _ in range(max(1, reps // 4)):
        ctrl.reset()
        for k in range(vec["u"].shape[0]):
            args = (vec["x"][k], vec["d"][k] if nd else None)
            refs = {} if vec["null"][k] else {"x_ref": vec["x_ref"][k], "u_ref": vec["u_ref"][k]}
            t0 = time.perf_counter()
            ctrl.step(*args, **refs)
            py.append(time.perf_counter() - t0)
    ctrl.reset()
    c_med, h_med, p_med = float(np.median(c_times)), float(np.median(c_host)), float(np.median(py))
    return {"exported_double_step_us_median": 1e6 * c_med, "python_one_call_step_us_median": 1e6 * p_med,
            "ratio_exported_over_python": c_med / p_med, "samples_exported": int(c_times.size),
            "samples_python": len(py), "python_step_is_one_native_call": bool(ctrl.native_step),
            "exported_cflags": flags, "exported_host_cpu_step_us_median": 1e6 * h_med,
            "ratio_exported_host_cpu_over_python": h_med / p_med, "exported_host_cpu_cflags": flags_host}


#: the float build's closed loops on the host (:func:`float_closed_loop`): UAM case 2's scenario (6 s, wind,
#: mass error, noise) and the cart-pole example's swing-up start, 150 steps
CARTPOLE_START, CARTPOLE_STEPS = (0.0, 0.0, 0.25, 0.0), 150


def float_closed_loop(key: str, ctrl: Any, single: Path, double: Path) -> dict[str, Any]:
    """The float build in closed loop on the host (``ExportedController``), its double build stepped on the
    same states as a shadow: the largest ``|u_float - u_double| / (1 + |u_double|)`` over all steps and over
    the steps where neither took the fallback, the float build's fallback steps, the largest hard-row value on
    the plant (``<= 0``: held) and whether the loop ends at rest (UAM: its ``stabilised``; cart-pole: pole
    within 0.01 rad and cart within 0.05 m of the origin)."""
    from ltvmpc import ExportedController
    f = ExportedController(single, model=ctrl.model)
    d = ExportedController(double, model=ctrl.model)
    m = ctrl.model
    if key == "uam_case2":
        from ltvmpc.simulation import run_uam, uam_scenario
        res = run_uam(f, uam_scenario(2, duration=6.0), shadow=d)
        s = res.summary()
        u, ud = np.asarray(res.u), np.asarray(res.u_shadow)
        fb = np.array([bool(v) for v in res.fallback])
        fb_d = np.zeros_like(fb)  # (the shadow's plans are not kept: its fallbacks are not counted)
        worst_row, at_rest, steps = s["max_margin_violation"], bool(s["stabilised"]), int(s["steps"])
    else:
        x = np.asarray(CARTPOLE_START, float)
        us, uds, fbs, fbds, rows = [], [], [], [], []
        hard = np.flatnonzero(~np.asarray(m.soft_constraints, bool)) if m.ng else np.zeros(0, int)
        for _ in range(CARTPOLE_STEPS):
            p, q = f.step(x), d.step(x)
            us.append(p.u), uds.append(q.u), fbs.append(bool(p.fallback)), fbds.append(bool(q.fallback))
            if hard.size:
                rows.append(float(np.max(m.constraints(x, p.u, np.zeros(m.nd))[hard])))
            x = m.step(x, p.u, np.zeros(m.nd))
        u, ud, fb, fb_d = np.array(us), np.array(uds), np.array(fbs), np.array(fbds)
        worst_row = max(rows) if rows else None
        at_rest, steps = bool(abs(x[2]) < 0.01 and abs(x[0]) < 0.05), CARTPOLE_STEPS
    rel = np.max(np.abs(u - ud) / (1.0 + np.abs(ud)), axis=1)
    solved = ~(fb | fb_d)
    return {"steps": steps, "fallback_steps": int(fb.sum()),
            "max_rel_error_vs_double": float(rel.max()),
            "max_rel_error_vs_double_solved_steps": float(rel[solved].max()) if solved.any() else None,
            "max_hard_row_on_plant": worst_row, "at_rest": at_rest}


def _controllers() -> dict[str, Any]:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))
    from cartpole import CartPole

    from ltvmpc import LTVMPC
    from ltvmpc.uam import uam_controller
    return {"uam_case2": lambda: uam_controller(2, solver="riccati", evaluation="jit"),
            "cartpole": lambda: LTVMPC(CartPole(), 20, Q=[10.0, 1.0, 10.0, 1.0], R=[0.1], beta=1.0,
                                       solver="riccati", evaluation="jit")}


def run(steps: int = 100, workdir: str | None = None) -> dict[str, Any]:
    """The whole benchmark (see the module docstring) as a JSON-ready dict."""
    import datetime

    from ltvmpc import __version__
    from ltvmpc.export import export_c
    res: dict[str, Any] = {"date": datetime.date.today().isoformat(), "ltvmpc": __version__, "tools": tools(),
                           "flags": {"arm": list(ARM_FLAGS) + list(STRICT), "qemu": f"-M {QEMU_MACHINE} -icount shift=0"},
                           "steps": steps, "controllers": {}}
    cross, emu = cross_unavailable(), qemu_unavailable()
    tmp = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="ltvmpc-embedded-"))
    res["instruction_count_check"] = calibrate(tmp / "calibration") if emu is None else {"skipped": emu}
    for key, make in _controllers().items():
        ctrl = make()
        entry: dict[str, Any] = {"N": ctrl.N, "nx": ctrl.model.nx, "nu": ctrl.model.nu}
        f_single = export_c(ctrl, tmp / f"{key}_float", name=f"{key}_f", precision="float", test_steps=steps)
        f_double = export_c(ctrl, tmp / f"{key}_double", name=f"{key}_d", test_steps=steps)
        nus = int(__import__("json").loads((f_single / "ltvmpc_export.json").read_text())["nu_solver"])
        if cross is None:
            build = cross_build(f_single, f"{key}_f", ctrl.model.nx, nus)
            entry["cortex_m4f_float"] = {k: v for k, v in build.items() if k != "elf"}
            entry["emulated"] = emulate(build["elf"]) if emu is None else {"skipped": emu}
        else:
            entry["cortex_m4f_float"] = {"skipped": cross}
            entry["emulated"] = {"skipped": cross}
        entry["float_closed_loop"] = float_closed_loop(key, ctrl, f_single, f_double)
        entry["host"] = host_timing(ctrl, f_double, f"{key}_d", steps)
        res["controllers"][key] = entry
    return res


#: The embedded benchmark's targets: (key, description, path in a controller's result, comparison, bound).
TARGETS = (
    ("uam_text", "UAM float build for Cortex-M4F, .text (bytes)", ("uam_case2", "cortex_m4f_float", "library",
                                                                    "text"), "<=", 64 * 1024),
    ("uam_ram", "UAM float build, .data + .bss with the workspace (bytes)", ("uam_case2", "cortex_m4f_float",
                                                                           "ram_bytes"), "<=", 32 * 1024),
    ("uam_agreement", "UAM float on emulated Cortex-M4 vs its double build, largest relative |du|",
     ("uam_case2", "emulated", "max_rel_error_vs_double"), "<=", 1e-3),
    ("uam_host_ratio", "exported double UAM step / Python one-call step, host, same run",
     ("uam_case2", "host", "ratio_exported_over_python"), "<=", 0.6),
)


def targets(res: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """``{key: {description, value, target, met}}`` for :data:`TARGETS` (``value`` None, ``met`` None where
    the run did not measure it)."""
    out = {}
    for key, desc, path, op, bound in TARGETS:
        v: Any = res.get("controllers", {})
        for part in path:
            v = v.get(part) if isinstance(v, dict) else None
        met = None if v is None else bool(v <= bound)
        out[key] = {"description": desc, "value": v, "target": f"{op} {bound:g}", "met": met}
    return out


def embedded_markdown(res: dict[str, Any]) -> str:
    """The embedded benchmark's tables (docs' "Deploying as C" page): per controller the Cortex-M4F sizes, the
    emulated float build's agreement and instructions per step, the host timing; then the targets."""
    names = {"uam_case2": "UAM case 2", "cartpole": "cart-pole"}
    ctrls = res.get("controllers", {})
    keys = [k for k in names if k in ctrls] + [k for k in ctrls if k not in names]

    def row(label: str, fmt: Any) -> str:
        return f"| {label} | " + " | ".join(fmt(ctrls[k]) for k in keys) + " |"

    def get(c: dict, *path: str) -> Any:
        for part in path:
            c = c.get(part, {}) if isinstance(c, dict) else {}
        return c if c != {} else None

    def num(v: Any, f: str) -> str:
        return "-" if v is None else format(v, f)

    head = "| | " + " | ".join(f"{names.get(k, k)} (N = {ctrls[k]['N']})" for k in keys) + " |"
    lines = [head, "|---|" + "---|" * len(keys),
             row("Cortex-M4F float library `.text` (`-Os`, bytes)",
                 lambda c: num(get(c, "cortex_m4f_float", "library", "text"), ",d")),
             row("`.data` + `.bss` of the library (bytes)",
                 lambda c: num((get(c, "cortex_m4f_float", "library", "data") or 0)
                               + (get(c, "cortex_m4f_float", "library", "bss") or 0), ",d")),
             row("workspace (bytes)", lambda c: num(get(c, "cortex_m4f_float", "workspace_bytes"), ",d")),
             row(f"float on emulated Cortex-M4 ({QEMU_MACHINE}) vs double, largest relative \\|du\\|",
                 lambda c: num(get(c, "emulated", "max_rel_error_vs_double"), ".1e")),
             row("fallback steps on the board", lambda c: num(get(c, "emulated", "fallback_steps"), "d")),
             row("float closed loop on the host (UAM: the 6 s scenario; cart-pole: 150 steps from a 0.25 rad "
                 "tilt): fallback steps",
                 lambda c: f"{num(get(c, 'float_closed_loop', 'fallback_steps'), 'd')} of "
                           f"{num(get(c, 'float_closed_loop', 'steps'), 'd')}"),
             row("float closed loop vs its double build on the same states, largest relative \\|du\\|: all "
                 "steps / steps neither fell back",
                 lambda c: f"{num(get(c, 'float_closed_loop', 'max_rel_error_vs_double'), '.1e')} / "
                           f"{num(get(c, 'float_closed_loop', 'max_rel_error_vs_double_solved_steps'), '.1e')}"),
             row("float closed loop: largest hard-row value on the plant (<= 0: held; a float build rounds to about "
                 "1e-7 of a row's scale), at rest at the end",
                 lambda c: f"{num(get(c, 'float_closed_loop', 'max_hard_row_on_plant'), '.1e')}, "
                           f"{ {True: 'yes', False: 'no', None: '-'}[get(c, 'float_closed_loop', 'at_rest')] }"),
             row("instructions per step on the emulated M4, mean / max",
                 lambda c: f"{num(get(c, 'emulated', 'instructions_per_step_mean'), ',.0f')} / "
                           f"{num(get(c, 'emulated', 'instructions_per_step_max'), ',.0f')}"),
             row("host: exported double step / Python one-call step (medians, us)",
                 lambda c: f"{num(get(c, 'host', 'exported_double_step_us_median'), '.1f')} / "
                           f"{num(get(c, 'host', 'python_one_call_step_us_median'), '.1f')} = "
                           f"{num(get(c, 'host', 'ratio_exported_over_python'), '.2f')}"),
             row("host: the export built for the host CPU (`ltvmpc.native.host_flags`, `-march=native` on "
                 "x86-64; not the Makefile's default) / Python one-call step (medians, us)",
                 lambda c: f"{num(get(c, 'host', 'exported_host_cpu_step_us_median'), '.1f')} / "
                           f"{num(get(c, 'host', 'python_one_call_step_us_median'), '.1f')} = "
                           f"{num(get(c, 'host', 'ratio_exported_host_cpu_over_python'), '.2f')}"),
             "", "| target | this run | bound | met |", "|---|---|---|---|"]
    for t in targets(res).values():
        v = t["value"]
        shown = "-" if v is None else (f"{v:,d}" if isinstance(v, int) else f"{v:.3g}")
        met = "not measured" if t["met"] is None else ("yes" if t["met"] else "**no**")
        desc = t["description"].replace("|", "\\|")
        lines.append(f"| {desc} | {shown} | {t['target']} | {met} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    """``python -m solvers_bench embedded [--json FILE] [--steps N]``."""
    import argparse
    p = argparse.ArgumentParser(prog="python -m solvers_bench embedded",
                                description="The exported C controller (UAM case 2, cart-pole) cross-compiled for a "
                                            "Cortex-M4F, run on QEMU's mps2-an386, and timed on the host against the "
                                            "Python one-call step.")
    p.add_argument("--json", default="bench-out/embedded.json", help="output JSON path")
    p.add_argument("--steps", type=int, default=100, help="closed-loop steps recorded as test vectors (>= 1)")
    a = p.parse_args(argv)
    from ltvmpc.cli import check_outputs
    from ltvmpc.exceptions import ConfigurationError
    check_outputs(a.json)
    if a.steps < 1:
        raise ConfigurationError(f"--steps must be >= 1, got {a.steps}")
    from .system import write_result
    res = run(a.steps)
    write_result(res, a.json)
    for key, e in res["controllers"].items():
        m4, emu, host = e["cortex_m4f_float"], e["emulated"], e["host"]
        size = ("skipped: " + m4["skipped"]) if "skipped" in m4 else (
            f".text {m4['library']['text']} B, .data {m4['library']['data']} B, .bss {m4['library']['bss']} B, "
            f"workspace {m4['workspace_bytes']} B")
        qemu = ("skipped: " + emu["skipped"]) if "skipped" in emu else (
            f"max rel. error vs double {emu['max_rel_error_vs_double']:.2e}, "
            f"{emu['instructions_per_step_mean']:.0f} instructions/step (mean)")
        print(f"  {key}: Cortex-M4F float {size}; QEMU {qemu}; host exported double "
              f"{host['exported_double_step_us_median']:.1f} us vs Python {host['python_one_call_step_us_median']:.1f} "
              f"us (ratio {host['ratio_exported_over_python']:.2f})")
    print(f"wrote {a.json}")
    return 0
