"""The JSON of ``python -m solvers_bench speed`` as typed structures: :class:`SpeedResult` and its parts.

Times are in microseconds (``_us``), milliseconds (``_ms``) or seconds (``_s``) as the key says; a horizon ``N``
is a key as a string (``"7"``, ``"100"``), as JSON has it. ``None`` (``null``) marks what was not run or not
measured. A result written before these types (``docs/_data/speed.json`` of an earlier run) may carry more
keys, from host probes that moved to ``tools/host_probe.py``: readers ignore them.
"""

from __future__ import annotations

from typing import Optional, TypedDict

#: a horizon's result per horizon ``N`` (a string key), None where it was not run
PerHorizon = dict[str, Optional[float]]


class StepParts(TypedDict):
    """Medians of a step's parts (us): ``solve_us`` the solver call (for a native step the interior point),
    ``assemble_us`` the QP's construction (for a native step the rest of the native call), ``python_us`` the
    rest of the step (linearisation, checks, Python)."""

    solve_us: float
    assemble_us: float
    python_us: float


class BackendTimes(TypedDict):
    """One controller of the interleaved replay, over its steps after the warm-up: median and 99th percentile
    of the whole step, the medians of the solver call, of the linearisation and of the QP's assembly (us), and
    its steps that fell back."""

    step_time_median_us: float
    step_time_p99_us: float
    solve_time_median_us: float
    failures: int
    linearize_median_us: float
    assemble_median_us: float


class _BlockStartsRequired(TypedDict):
    first_median_us: Optional[float]
    others_median_us: float
    others_p99_over_median: float
    first_share_of_slowest: float


class BlockStarts(_BlockStartsRequired, total=False):
    """The best backend's steps in the interleaved replay, split into the first step of each block (it runs
    after every other controller stepped through the block before: ``first_median_us``, None with one block)
    and the others (``others_median_us``, ``others_p99_over_median``); ``first_share_of_slowest``: the share
    of first steps among the 1 % slowest; ``first_parts``, ``others_parts``: both split into their parts."""

    first_parts: StepParts
    others_parts: StepParts


class WorkingSet(TypedDict):
    """The native call's footprint (:meth:`ltvmpc.LTVMPC.working_set`): its arrays, their bytes and the
    distinct 4 KiB pages they span."""

    arrays: int
    bytes: int
    pages: int


class Peak(TypedDict):
    """One core's peak double-precision rate: clock (MHz, None when unknown), widest SIMD set, flops per cycle
    with every lane and two FMA units busy, and their product (GFLOP/s, None when the clock is unknown)."""

    mhz: Optional[float]
    simd: str
    flops_per_cycle: int
    gflops: Optional[float]


class _FlopFloorRequired(TypedDict):
    nx: int
    nu: int
    N: int
    rows_dense: int
    rows_bound: int
    factorization_flops: int
    iteration_flops: int
    iterations_median: float
    solve_median_us: float
    us_per_iteration: float
    gflops_achieved: float
    peak: Peak


class FlopFloor(_FlopFloorRequired, total=False):
    """``riccati``'s interior point at one horizon against the flop floor (:func:`solvers_bench.floor.floor_of`):
    the stage sizes and rows, the flops of one factorisation and of one iteration (counted from the C code),
    the median iterations and solve time, the rate achieved, the core's :class:`Peak`, and where the peak is
    known the share of it achieved and the floor of the solve (us: iterations x flops / peak)."""

    fraction_of_peak: float
    solve_floor_us: float


class SoloSteps(TypedDict):
    """``riccati+jit`` stepping through the states alone, one step after another (no other controller
    between its steps; :func:`solvers_bench.floor.solo_steps`): the step's median, p99 and their ratio (us),
    the interior point's iterations (median, p99) and the p99 / median of the time per iteration."""

    median_us: float
    p99_us: float
    p99_over_median: float
    iterations_median: float
    iterations_p99: float
    per_iteration_p99_over_median: float


class _PacedStepsRequired(TypedDict):
    median_us: float
    p99_us: float
    max_us: float
    p99_over_median: float
    parts: StepParts
    period_s: float


class PacedSteps(_PacedStepsRequired, total=False):
    """``riccati+jit`` as a control loop runs it, one step at each tick of the sample time, the thread
    sleeping in between (:func:`solvers_bench.floor.paced_steps`): the step's median, p99, maximum and
    p99 / median (us), its parts, and the mean time between two steps (s). With ``ctrl.warm()`` before each
    tick also its lead (ms) and the warm call's median time (us)."""

    warm_lead_ms: float
    warm_median_us: float


#: the median step (us) with references that move at every step, per form
#: (:func:`solvers_bench.speed.reference_steps`): none, a state reference held over the horizon, one per stage,
#: and the held one with an input reference per stage
ReferenceSteps = TypedDict("ReferenceSteps", {"none": float, "x_ref held": float, "x_ref per stage": float,
                                              "x_ref and u_ref": float})


class ConvergedSteps(TypedDict):
    """The converged LTV iteration beside the real-time iteration (:func:`solvers_bench.speed.converged_steps`):
    ``riccati`` with ``evaluation`` (``"jit"`` with a C compiler) at ``iterations`` (3) and at 1, replaying the
    same states interleaved."""

    #: the converged controller's ``iterations`` (the SQP with its line search)
    iterations: int
    #: the per-step evaluation both controllers use
    evaluation: str
    #: median step (us) of the one-iteration controller
    one_iteration_median_us: float
    #: median step (us) of the ``iterations`` controller, on the same states
    converged_median_us: float
    #: ``converged_median_us / one_iteration_median_us``
    ratio: float
    #: whether each controller's steps take the native one-call path (``ctrl.native_step``)
    one_iteration_native: bool
    converged_native: bool
    #: steps of the ``iterations`` controller that applied the fallback
    failures: int


class StageWeightSteps(TypedDict):
    """Per-stage weights beside constant ones (:func:`solvers_bench.speed.stage_weight_steps`): ``riccati``
    with ``evaluation`` on the case-2 weights held over the horizon and ramped along it (``Q_k``, ``R_k`` from
    half the case's weights at stage 0 to the case's at the last, so the terminal LQR is the same), replaying
    the same states interleaved."""

    #: the per-step evaluation both controllers use
    evaluation: str
    #: median step (us) with the weights held over the horizon
    constant_median_us: float
    #: median step (us) with the ramped per-stage weights, on the same states
    per_stage_median_us: float
    #: ``per_stage_median_us / constant_median_us``
    ratio: float
    #: whether each controller's steps take the native one-call path
    constant_native: bool
    per_stage_native: bool
    #: steps of the per-stage controller that applied the fallback
    failures: int


class WarmStartRow(TypedDict):
    """One start of :func:`solvers_bench.floor.warm_start_study`: the mean and largest iterations over the QPs
    it solved (None when it solved none) and the QPs it did not solve from that start."""

    mean_iterations: Optional[float]
    max_iterations: Optional[float]
    failures: int


class Target(TypedDict):
    """One of the speed benchmark's targets judged on the run: what it is, the value measured (None: not
    measured in this run), the bound (``"<= 100"``) and whether the value meets it (None: not measured)."""

    description: str
    value: Optional[float]
    target: str
    met: Optional[bool]


class Machine(TypedDict):
    """Where and when a benchmark ran: CPU name, logical cores, Python version, platform, ISO date."""

    cpu: str
    cores: Optional[int]
    python: str
    platform: str
    date: str


class _SpeedResultRequired(TypedDict):
    backends: dict[str, BackendTimes]
    states: int
    warmup: int
    case: int
    horizon: int
    ts: float
    interleave_block: int
    nmpc_step_time_median_us: float
    nmpc_failures: int
    best_backend: str
    block_starts: BlockStarts
    working_set: Optional[WorkingSet]
    speed_ratio_vs_nmpc: float
    overhead_ratio: float
    horizon_scaling_evaluation: str
    horizon_scaling_backend: Optional[str]
    horizon_scaling: PerHorizon
    horizon_scaling_all: dict[str, PerHorizon]
    condensed: dict[str, PerHorizon]
    condensed_stopped: dict[str, dict[str, str]]
    targets: dict[str, Target]
    machine: Machine
    versions: dict[str, str]


class SpeedResult(_SpeedResultRequired, total=False):
    """The result of :func:`solvers_bench.speed.run_speed`, as written to its JSON.

    Always present:

    - ``backends``: every controller of the interleaved replay by key (``<solver>``, ``+condensed`` for the
      condensed formulation, ``+jit`` / ``+numpy`` for those per-step evaluations), :class:`BackendTimes`;
    - the replay's settings: ``states`` replayed, ``warmup`` steps left out, ``case``, ``horizon``, sample time
      ``ts`` (s) and ``interleave_block``;
    - ``nmpc_step_time_median_us`` and ``nmpc_failures``: the NMPC reference (IPOPT) in the same replay;
    - ``best_backend``: the fastest without failures; ``block_starts`` (:class:`BlockStarts`) and
      ``working_set`` (:class:`WorkingSet`, None without a native call) of it; ``speed_ratio_vs_nmpc`` (NMPC
      median / its median) and ``overhead_ratio`` (its step median / its solve median);
    - the horizon scaling: ``horizon_scaling_all`` (every persistent sparse backend, median us per N, None where
      it was predicted over the budget), ``horizon_scaling_backend`` (the fastest at the largest N) and its row
      ``horizon_scaling``, with the evaluation ``horizon_scaling_evaluation``;
    - the condensed formulation: ``condensed`` (dense solvers, median us per N) and ``condensed_stopped`` (the
      reason per N where a replay stopped at a step over ``STOP_FACTOR`` times the budget);
    - ``targets`` (:class:`Target` by key), ``machine`` (:class:`Machine`) and ``versions`` (package: version).

    Present when measured: ``scaling_slope`` (least-squares slope of log step time against log N, N >= 25)
    from ``scaling_slope_replay`` (those horizons replayed side by side, median us); ``condensed_best`` and
    ``sparse_overtakes_condensed_at_N``; ``peak_rss_mb_N400`` (MB, a 10 s run at N = 400 in a child process);
    and with ``riccati``: ``flop_floor`` (:class:`FlopFloor` at N = 7 and 100), ``warm_start``
    (:class:`WarmStartRow` per start), ``jitter_solo`` (:class:`SoloSteps`; the name is an earlier run's),
    ``paced_steps`` and ``paced_steps_warmed`` (:class:`PacedSteps`, without and with ``ctrl.warm()``) and
    ``reference_steps`` (:data:`ReferenceSteps`), ``converged_steps`` (:class:`ConvergedSteps`) and
    ``stage_weight_steps`` (:class:`StageWeightSteps`).
    """

    scaling_slope_replay: dict[str, float]
    scaling_slope: float
    condensed_best: PerHorizon
    sparse_overtakes_condensed_at_N: Optional[int]
    peak_rss_mb_N400: float
    flop_floor: dict[str, FlopFloor]
    warm_start: dict[str, WarmStartRow]
    jitter_solo: SoloSteps
    paced_steps: PacedSteps
    paced_steps_warmed: PacedSteps
    reference_steps: ReferenceSteps
    converged_steps: ConvergedSteps
    stage_weight_steps: StageWeightSteps
