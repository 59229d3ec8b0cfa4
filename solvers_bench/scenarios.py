"""Benchmark scenarios: each fully determined by its fields (case, horizon, sample time, tilt, seed, duration)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run of the paper's system (wind preview)."""

    case: int
    horizon: int = 7
    ts: float = 0.02
    theta0_deg: float = 25.0
    seed: int = 0
    duration: float = 10.0

    @property
    def name(self) -> str:
        return (f"case{self.case}_N{self.horizon}_ts{self.ts:g}_th{self.theta0_deg:+g}_s{self.seed}"
                + ("" if self.duration == 10.0 else f"_T{self.duration:g}"))

    def as_dict(self) -> dict:
        return asdict(self)


def quick() -> list[Scenario]:
    """The paper's defaults, cases 1 and 2."""
    return [Scenario(1), Scenario(2)]


def paper() -> list[Scenario]:
    """The paper's sweeps (Figs. 5-10): N in {5..8}, Ts (case 1: 0.01-0.04 s, case 2: 0.02-0.05 s), theta0."""
    out = []
    for case, ts_list in ((1, (0.01, 0.02, 0.03, 0.04)), (2, (0.02, 0.03, 0.04, 0.05))):
        out += [Scenario(case, horizon=N) for N in (5, 6, 8)]
        out += [Scenario(case, ts=ts) for ts in ts_list if ts != 0.02]
        out += [Scenario(case, theta0_deg=th) for th in (15.0, -15.0, -25.0)]
    return out


def long_horizons() -> list[Scenario]:
    """Longer horizons to show scaling (shorter runs: the transient is what costs)."""
    return [Scenario(c, horizon=N, duration=4.0) for c in (1, 2) for N in (25, 100)]


def seeds() -> list[Scenario]:
    """Several wind/noise seeds of case 2."""
    return [Scenario(2, seed=s) for s in (1, 2, 3)]


def full() -> list[Scenario]:
    """Every scenario of the suite."""
    return quick() + paper() + long_horizons() + seeds()
