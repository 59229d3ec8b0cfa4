"""Small argument checks shared by the public constructors.

Each helper either returns a clean float64 array or raises a :mod:`ltvmpc.exceptions` error that names the
argument, the value received and what would be valid.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import ConfigurationError, NonFiniteError, ShapeError


#: Arrays up to this size are checked value by value in Python (one NumPy call costs more than the loop).
SMALL = 64
#: the float64 dtype (NumPy's builtin descriptor, shared by every native-order float64 array)
F64 = np.dtype(np.float64)


def all_finite(a: np.ndarray) -> bool:
    """True when every entry of the float array ``a`` is finite (no NaN, no infinity)."""
    if a.size <= SMALL:
        return all(map(math.isfinite, a.ravel().tolist()))
    return bool(np.isfinite(a).all())


def as_vector(value: ArrayLike, name: str, size: int, *, allow_inf: bool = False) -> np.ndarray:
    """Return ``value`` as a float64 vector of length ``size`` or raise."""
    if type(value) is np.ndarray and value.dtype is F64 and value.shape == (size,):
        arr = value  # (already what np.asarray returns for it; this skips its dtype conversion)
    else:
        arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 and size == 1:
        arr = arr.reshape(1)
    if arr.shape != (size,):
        raise ShapeError(f"{name} must have shape ({size},), got shape {arr.shape}")
    if allow_inf:
        if np.isnan(arr).any():
            raise NonFiniteError(f"{name} contains NaN: {arr}")
    elif not all_finite(arr):
        raise NonFiniteError(f"{name} must be finite, got {arr}")
    return arr


def as_array(value: ArrayLike, name: str, shape: Sequence[int]) -> np.ndarray:
    """Return ``value`` as a finite float64 array of exactly ``shape`` or raise."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != tuple(shape):
        raise ShapeError(f"{name} must have shape {tuple(shape)}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise NonFiniteError(f"{name} must be finite, got {arr}")
    return arr


def as_weight(value: ArrayLike | None, name: str, size: int, *, definite: bool = True) -> np.ndarray:
    """Return a symmetric weight matrix of shape ``(size, size)``.

    A 1-D input of length ``size`` is read as a diagonal. ``definite=True`` requires positive definite,
    otherwise positive semidefinite.
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        if arr.shape != (size,):
            raise ShapeError(f"{name} diagonal must have length {size}, got shape {arr.shape}")
        arr = np.diag(arr)
    arr = as_array(arr, name, (size, size))
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-12):
        raise ConfigurationError(f"{name} must be symmetric, got {arr.tolist()}")
    eig = np.linalg.eigvalsh(arr)
    eig_min = float(eig.min())
    floor = 1e-12 * max(float(np.abs(eig).max()), 1e-300)
    if definite and eig_min <= floor:
        raise ConfigurationError(
            f"{name} must be positive definite, its smallest eigenvalue is {eig_min:.3g} "
            f"(must be > 1e-12 x the largest, {floor:.3g})")
    if not definite and eig_min < -1e-12 * max(1.0, np.abs(arr).max()):
        raise ConfigurationError(
            f"{name} must be positive semidefinite, its smallest eigenvalue is {eig_min:.3g} (must be >= 0)")
    return 0.5 * (arr + arr.T)


def positive(value: float, name: str, *, strict: bool = True) -> float:
    """Return ``value`` as a finite float that is > 0 (or >= 0 with ``strict=False``)."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(v) or (v <= 0.0 if strict else v < 0.0):
        rng = "> 0" if strict else ">= 0"
        raise ConfigurationError(f"{name} must be finite and {rng}, got {value!r}")
    return v


def positive_int(value: int, name: str, minimum: int = 1) -> int:
    """Return ``value`` as an int >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigurationError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ConfigurationError(f"{name} must be an integer >= {minimum}, got {value}")
    return int(value)
