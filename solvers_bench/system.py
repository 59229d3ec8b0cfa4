"""Machine and package-version facts for benchmark reports."""

from __future__ import annotations

import datetime
import os
import platform
from importlib import metadata

PACKAGES = ("ltvmpc", "numpy", "scipy", "qpsolvers", "osqp", "clarabel", "piqp", "proxsuite", "casadi",
            "daqp", "quadprog", "scs", "highspy", "qpmpc", "tinympc", "do-mpc")


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict:
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "date": datetime.datetime.now().isoformat(timespec="seconds")}


def versions() -> dict:
    out = {}
    for p in PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            pass
    return out
