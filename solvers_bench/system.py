"""Machine and package-version facts for benchmark reports."""

from __future__ import annotations

import datetime
import os
import platform
from importlib import metadata
from pathlib import Path

from .speed_types import Machine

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


def machine_info() -> Machine:
    """Where and when a benchmark runs: ``{cpu, cores, python, platform, date}``."""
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


def write_result(res: dict, path: "str | os.PathLike[str]") -> Path:
    """Write a benchmark result as JSON to ``path`` (creating its folder), stamped with :func:`machine_info`
    and :func:`versions` unless it carries them already; returns the path."""
    import json
    res.setdefault("machine", machine_info())
    res.setdefault("versions", versions())
    from ltvmpc.atomic import write_text  # (a temporary file renamed into place: never a truncated file)
    return write_text(path, json.dumps(res, indent=2) + "\n")
