"""Construction-time checks of a backend's solver settings (``LTVMPC(..., solver_options=...)``).

A setting the solver does not know, or a value its own setter or setup rejects, would otherwise surface only
at the first solve, as a failed solve at *every* step (the backend never raises, so each step falls back). The
native backends therefore check their settings when they are created:

* the names against the solver's own list of settings, read from the installed solver package
  (``clarabel.DefaultSettings()``'s attributes, OSQP's ``OSQPSettings`` fields, PIQP's and ProxSuite's
  settings objects, DAQP's ``Model().settings``), with a did-you-mean suggestion
  (:func:`difflib.get_close_matches`);
* the values by giving them to the solver's own settings object (its type checks) and, where the solver
  validates settings when it is set up (Clarabel, OSQP, PIQP), by setting up a one-variable QP with them.

Each failure is a :class:`~ltvmpc.ConfigurationError` naming the setting and its value.
"""

from __future__ import annotations

import difflib
from typing import Any, Callable, Iterable, Mapping

from ..exceptions import ConfigurationError


def public_settings(obj: Any) -> list[str]:
    """The sorted public, non-callable attribute names of a solver's settings object ``obj``."""
    names = []
    for k in dir(obj):
        if k.startswith("_"):
            continue
        try:
            if callable(getattr(obj, k)):
                continue
        except Exception:  # (a property that cannot be read is still a setting name)
            pass
        names.append(k)
    return sorted(names)


def check_names(solver: str, settings: Mapping[str, Any], known: Iterable[str]) -> None:
    """Raise :class:`~ltvmpc.ConfigurationError` when ``settings`` has a name that solver ``solver`` does not
    know (``known``), suggesting the closest known names (the message style of solver 'riccati')."""
    valid = sorted(set(known))
    unknown = sorted(k for k in settings if k not in valid)
    if not unknown:
        return
    hints = []
    for k in unknown:
        close = difflib.get_close_matches(str(k), valid, n=3)
        if close:
            hints.append(f"{k!r}: did you mean {' or '.join(repr(c) for c in close)}?")
    hint = f" ({'; '.join(hints)})" if hints else ""
    raise ConfigurationError(f"unknown setting(s) {unknown} for solver {solver!r}{hint}; valid: {valid}")


def apply_settings(solver: str, target: Any, settings: Mapping[str, Any]) -> None:
    """Set every entry of ``settings`` on the solver's settings object ``target`` (``setattr``), turning a
    value its setter rejects (wrong type, out of its integer range) into a
    :class:`~ltvmpc.ConfigurationError` naming the setting and the value."""
    for k, v in settings.items():
        default = getattr(target, k, None)
        try:
            setattr(target, k, v)
        except Exception as exc:  # (pybind/Cython setters raise TypeError, ValueError or OverflowError)
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            why = type(exc).__name__ + (f": {first}" if first and not first.startswith("(") else "")
            raise ConfigurationError(f"solver {solver!r}: setting {k}={v!r} is rejected by the solver (it takes "
                                     f"{type(default).__name__} values, e.g. its default {default!r}; {why})") from None


def check_setup(solver: str, settings: Mapping[str, Any], trial: Callable[[Mapping[str, Any]], str | None]) -> None:
    """Run ``trial(settings)`` (a one-variable QP set up, and where needed solved, with ``settings``): it
    returns None when the solver takes them, else the solver's reason. On a refusal, each setting is tried alone
    to name the one(s) at fault in the :class:`~ltvmpc.ConfigurationError`."""
    if not settings:  # (the backends' own defaults need no trial)
        return
    reason = _trial(trial, settings)
    if reason is None:
        return
    bad = [f"{k}={v!r}" for k, v in settings.items() if _trial(trial, {k: v}) is not None]
    which = ", ".join(bad) if bad else ", ".join(f"{k}={v!r}" for k, v in settings.items())
    raise ConfigurationError(f"solver {solver!r}: setting(s) {which} rejected by the solver's setup ({reason})")


def _trial(trial: Callable[[Mapping[str, Any]], str | None], settings: Mapping[str, Any]) -> str | None:
    try:
        return trial(settings)
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}"
