"""``ExportedController``: an exported C folder built with the system C compiler and run through ctypes.

It follows the controller protocol of :func:`~ltvmpc.simulate` (``model``, ``horizon``, ``step``,
``reset``), so a test or ``simulate(..., shadow=...)`` can hold the C step against the Python controller.
A forecast or reference left out (``None``) is passed as NULL: the C step's default, zero, which is the
Python controller's default too.
"""

from __future__ import annotations

import ctypes
import json
import subprocess
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..exceptions import ConfigurationError, NonFiniteError, ShapeError
from ..validation import as_vector
from .package import CFLAGS, sources
from .writer import MANIFEST

_FALLBACKS = {1: "shifted previous plan", 2: "LQR law"}


def build_shared(folder: Path, name: str, nx: int, nu_solver: int, with_model: bool) -> Path:
    """Compile the folder's library as a shared object ``folder/_host/lib<name>.so`` with the system C
    compiler (the Makefile's flags plus ``-fPIC``); raises :class:`ConfigurationError` with the compiler's
    message when it fails."""
    from ..native import c_compiler
    cc = c_compiler()
    if cc is None:
        raise ConfigurationError("ExportedController needs a C compiler (set CC, or install gcc)")
    out = folder / "_host"
    out.mkdir(exist_ok=True)
    objs = []
    for src in sources(name, with_model):
        obj = out / (src[:-2] + ".o")
        extra = [f"-DNX={nx}", f"-DNU={nu_solver}"] if src.endswith("_solver.c") else []
        cmd = [cc, *CFLAGS, "-fPIC", *extra, "-c", str(folder / src), "-o", str(obj)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise ConfigurationError(f"ExportedController: compiling {src} failed:\n{r.stderr.strip()[:4000]}")
        objs.append(str(obj))
    so = out / f"lib{name}.so"
    r = subprocess.run([cc, "-shared", "-o", str(so), *objs, "-lm"], capture_output=True, text=True)
    if r.returncode != 0:
        raise ConfigurationError(f"ExportedController: linking lib{name}.so failed:\n{r.stderr.strip()[:4000]}")
    return so


class ExportedController:
    """An exported controller folder (:func:`~ltvmpc.export.export_c`), built and loaded.

    ``folder`` the export's folder (with its ``ltvmpc_export.json``); ``model`` the prediction model, for
    :attr:`model` (default: a namespace with the sizes and sample time of the manifest). Raises
    :class:`~ltvmpc.ConfigurationError` when the folder is not an export or does not build (never a silent
    fallback to Python).
    """

    def __init__(self, folder: str | Path, model: Any = None) -> None:
        path = Path(folder)
        try:
            man = json.loads((path / MANIFEST).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigurationError(f"{str(path)!r} is not an ltvmpc export (no readable {MANIFEST})") from exc
        self.folder = path
        self.name: str = man["name"]
        self.precision: str = man["precision"]
        self.nx, self.nu, self.nd, self.N = int(man["nx"]), int(man["nu"]), int(man["nd"]), int(man["N"])
        self._nd_api = int(man["nd_api"])
        if model is not None and (model.nx, model.nu, model.nd) != (self.nx, self.nu, self.nd):
            raise ConfigurationError(f"model sizes (nx, nu, nd) = {(model.nx, model.nu, model.nd)} differ from the "
                                     f"export's {(self.nx, self.nu, self.nd)}")
        self._model = model if model is not None else SimpleNamespace(nx=self.nx, nu=self.nu, nd=self.nd,
                                                                      ts=float(man["ts"]))
        so = build_shared(path, self.name, self.nx, int(man["nu_solver"]), man["kind"] != "constant")
        self._lib = ctypes.CDLL(str(so))
        self._real = np.float32 if self.precision == "float" else np.float64
        creal = ctypes.c_float if self.precision == "float" else ctypes.c_double
        info_t = type(f"{self.name}_info", (ctypes.Structure,), {"_fields_": [
            ("status", ctypes.c_int), ("fallback", ctypes.c_int), ("iterations", ctypes.c_int), ("slack", creal)]})
        self._info = info_t()
        size = getattr(self._lib, f"{self.name}_workspace_size")
        size.restype = ctypes.c_ulong
        self._ws = np.zeros(-(-int(size()) // 8) + 1, np.uint64)  # (8-byte aligned)
        self._init = getattr(self._lib, f"{self.name}_init")
        self._init.argtypes = [ctypes.c_void_p]
        self._init.restype = None
        self._step = getattr(self._lib, f"{self.name}_step")
        self._step.argtypes = [ctypes.c_void_p] * 7
        self._step.restype = ctypes.c_int
        self._plan = getattr(self._lib, f"{self.name}_plan")
        self._plan.argtypes = [ctypes.c_void_p] * 3
        self._plan.restype = None
        self._bufs = {k: np.zeros(n, self._real) for k, n in (
            ("x", self.nx), ("d", self.N * self._nd_api), ("x_ref", (self.N + 1) * self.nx),
            ("u_ref", self.N * self.nu), ("u", self.nu), ("X", (self.N + 1) * self.nx), ("U", self.N * self.nu))}
        self.reset()

    @property
    def model(self) -> Any:
        """The prediction model given at construction (or a namespace with ``nx``, ``nu``, ``nd``, ``ts``)."""
        return self._model

    @property
    def horizon(self) -> int:
        """Prediction horizon N."""
        return self.N

    def reset(self) -> None:
        """Forget the previous plan (``NAME_init``)."""
        self._init(self._ws.ctypes.data)

    def _stack(self, a: ArrayLike, rows: int, cols: int, what: str) -> np.ndarray:
        A = np.asarray(a, float)
        if A.shape == (cols,) or (cols == 1 and A.ndim == 0):
            A = np.tile(A.reshape(1, cols), (rows, 1))
        if A.shape != (rows, cols):
            raise ShapeError(f"{what} must have shape ({cols},) or ({rows}, {cols}), got {A.shape}")
        if not np.isfinite(A).all():
            raise NonFiniteError(f"{what} must be finite")
        return A

    def step(self, x: ArrayLike, d: ArrayLike | None = None, *, x_ref: ArrayLike | None = None,
             u_ref: ArrayLike | None = None, u_prev: ArrayLike | None = None) -> Any:
        """One step of the C controller; arguments as :meth:`ltvmpc.LTVMPC.step` (``u_prev`` is checked and
        unused: the riccati controller has no rate terms). Returns a :class:`~ltvmpc.Plan`."""
        from ..controller import Plan
        b = self._bufs
        b["x"][:] = as_vector(x, "state x", self.nx)
        if u_prev is not None:
            as_vector(u_prev, "u_prev", self.nu)
        given = {"d": d is not None and self.nd > 0, "x_ref": x_ref is not None, "u_ref": u_ref is not None}
        if d is not None and self.nd:
            b["d"][:] = self._stack(d, self.N, self.nd, "disturbance d").ravel()
        if x_ref is not None:
            b["x_ref"][:] = self._stack(x_ref, self.N + 1, self.nx, "x_ref").ravel()
        if u_ref is not None:
            b["u_ref"][:] = self._stack(u_ref, self.N, self.nu, "u_ref").ravel()
        p = lambda k: b[k].ctypes.data
        q = lambda k: b[k].ctypes.data if given[k] else None  # (None: NULL, the C step's default, zero)
        r = self._step(self._ws.ctypes.data, p("x"), q("d"), q("x_ref"), q("u_ref"), p("u"),
                       ctypes.addressof(self._info))
        if r < 0:
            raise NonFiniteError("the exported step refused its arguments (non-finite)")
        self._plan(self._ws.ctypes.data, p("X"), p("U"))
        info = self._info
        status = "optimal" if r == 0 else f"failed (exported status {info.status})"
        fallback = ""
        if r != 0:
            fallback = _FALLBACKS.get(info.fallback & 3, "fallback")
            if info.fallback & 4:
                fallback += ", no input meets the hard rows: least-violating input"
            fallback += f" ({status})"
        return Plan(u=b["u"].astype(float), X=b["X"].astype(float).reshape(self.N + 1, self.nx),
                    U=b["U"].astype(float).reshape(self.N, self.nu), status=status, fallback=fallback,
                    slack_max=float(info.slack), iteration_status=[status], solver_iterations=int(info.iterations))
