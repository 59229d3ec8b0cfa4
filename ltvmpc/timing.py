"""Side-by-side step timing: several controllers stepped through the same recorded calls, interleaved.

A shared machine has slow periods; timing controller A in one run and controller B in a later run lets such
a period land on one of them only. :func:`replay_interleaved` cuts the recorded calls into blocks of
consecutive steps and, for each block, lets every controller step through it in turn (each keeping its own
warm starts over the whole sequence), so slow periods hit all controllers alike while each still runs with
its own data in cache, as it would alone. :class:`CallRecorder` records the calls a closed loop makes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from .controller import Controller, Plan


class CallRecorder:
    """Wraps a controller and keeps the arguments ``(x (nx,), d (N, nd) or None)`` of every ``step`` call.

    Everything else (``model``, ``horizon``, ``solver_name``, ...) is the wrapped controller's.
    """

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.calls: list[tuple[np.ndarray, np.ndarray | None]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.controller, name)

    def reset(self) -> None:
        """Reset the controller and forget the recorded calls."""
        self.calls = []
        self.controller.reset()

    def step(self, x: ArrayLike, d: ArrayLike | None = None, **references: Any) -> Plan:
        """Record ``(x, d)`` and forward the call (with any references)."""
        self.calls.append((np.array(x, float), None if d is None else np.array(d, float)))
        return self.controller.step(x, d, **references)


def replay_interleaved(controllers: dict, calls: Any, block: int = 25, breakdown: dict | None = None) -> dict:
    """Step every controller through ``calls`` (a sequence of ``(x, d)``, or ``{name: sequence}`` of equal
    lengths when the controllers need different calls, e.g. forecasts for different horizons) interleaved in
    blocks of ``block`` calls (``block=1`` alternates at every call: every step then starts with cold caches).

    Every controller is reset first. Returns ``{name: (total (K,), solve (K,), failures)}``: seconds per
    call, and the number of calls that ended in a fallback. A dict passed as ``breakdown`` receives
    ``{name: {"linearize": (K,), "assemble": (K,)}}`` (seconds; zeros for controllers that do not report them).
    """
    own = ({n: list(calls[n]) for n in controllers} if isinstance(calls, dict)
           else dict.fromkeys(controllers, list(calls)))
    lengths = {len(v) for v in own.values()}
    if len(lengths) > 1:
        from .exceptions import ShapeError
        raise ShapeError(f"every controller needs the same number of calls, got {sorted(lengths)}")
    K, block = lengths.pop() if lengths else 0, max(1, int(block))
    out: dict[str, list] = {}
    parts: dict[str, dict[str, np.ndarray]] = {}
    for name, c in controllers.items():
        c.reset()
        out[name] = [np.empty(K), np.empty(K), 0]
        parts[name] = {"linearize": np.zeros(K), "assemble": np.zeros(K)}
    for start in range(0, K, block):
        for name, c in controllers.items():
            rec, part, seq = out[name], parts[name], own[name]
            for k in range(start, min(K, start + block)):
                x, d = seq[k]
                plan = c.step(x, d)
                rec[0][k], rec[1][k] = plan.times["total"], plan.times.get("solve", plan.times["total"])
                for key in part:
                    part[key][k] = plan.times.get(key, 0.0)
                rec[2] += bool(plan.fallback)
    if breakdown is not None:
        breakdown.update(parts)
    return {n: tuple(v) for n, v in out.items()}
