"""The whole step in one native call (LinearModel with riccati): the same plans as the Python step, with
moving references, forecasts, path rows, a terminal ellipse and per-stage matrices; steps the call does not
accept go through the Python step; clear errors when it is required but not possible."""

import numpy as np
import pytest

from ltvmpc import LTVMPC, ConfigurationError, LinearModel
from ltvmpc.controller import Plan
from test_linear_model import TS, A, B, C, D, E, F, H  # (the same linear model: one unstable mode, one row)

N = 12


def linear(soft=False, per_stage=False):
    A_, B_ = (np.stack([A * (1.0 + 0.01 * k) for k in range(N)]), np.stack([B] * N)) if per_stage else (A, B)
    return LinearModel(A_, B_, TS, [-2.0, -2.0], [2.0, 2.0], c=[0.0, 0.01, 0.0], E=E, C=C, D=D, F=F, h=H,
                       x_ub=[np.inf, 1.5, np.inf], x_lb=[-np.inf, -1.5, -np.inf], soft_constraints=[soft])


def pair(model, **kw):
    kw = dict(horizon=N, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1], solver="riccati", P=np.eye(3) * 10.0, **kw)
    native, python = LTVMPC(model, native_step=True, **kw), LTVMPC(model, native_step=False, **kw)
    assert native.native_step and not python.native_step
    return native, python


def assert_same(a, b):
    """The same plan up to rounding: the affine map sums the QP's vectors in another order (1e-16 apart),
    which the solve turns into differences of about 1e-11. Every other attribute is the same, of the same
    type, in the same order (the one call builds its Plan without the dataclass's __init__), and the times
    have the same keys, the total at least the parts."""
    assert a.solver_iterations == b.solver_iterations and a.solver_iterations is not None
    for name in ("u", "U", "X"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-9, err_msg=name)
    assert abs(a.objective - b.objective) <= 1e-9 * (1.0 + abs(b.objective))
    assert abs(a.slack_max - b.slack_max) <= 1e-9
    va, vb = vars(a), vars(b)
    assert list(va) == list(vb)
    for name in set(va) - {"u", "U", "X", "objective", "slack_max", "times"}:
        assert va[name] == vb[name] and type(va[name]) is type(vb[name]), name
    for name in ("u", "U", "X"):
        assert type(va[name]) is np.ndarray and va[name].flags.owndata, name  # (a copy of no buffer)
    assert list(a.times) == list(b.times) == ["linearize", "assemble", "solve", "total"]
    assert all(type(t) is float and t >= 0.0 for t in a.times.values())
    assert a.times["total"] >= a.times["assemble"] + a.times["solve"]


@pytest.mark.parametrize("case", ["hard rows", "soft rows", "terminal ellipse", "per-stage matrices",
                                  "terminal rows"])
def test_the_native_step_gives_the_python_steps_plans(case):
    model = linear(soft=case == "soft rows", per_stage=case == "per-stage matrices")
    native, python = pair(model, beta=0.5 if case == "terminal ellipse" else None,
                          terminal_constraints=case == "terminal rows")
    rng = np.random.default_rng(1)
    x = np.array([0.3, 0.0, -0.2])
    for k in range(30):
        # a per-stage state reference and an input reference that move every step, a changing forecast
        x_ref = np.outer(np.ones(N + 1), [0.5 * np.sin(0.2 * k), 0.0, 0.0])
        x_ref[:, 1] = np.linspace(0.0, 0.1 * np.cos(0.3 * k), N + 1)
        u_ref = np.full(2, 0.05 * k % 0.3)
        d = rng.uniform(-1.0, 1.0, (N, 1))
        a, b = native.step(x, d, x_ref=x_ref, u_ref=u_ref), python.step(x, d, x_ref=x_ref, u_ref=u_ref)
        assert_same(a, b)
        assert not a.fallback
        x = model.step(x, a.u, d[0]) + rng.normal(0.0, 0.01, 3)


def test_zero_references_after_moving_ones_are_zero_again():
    """The native buffers hold the references of the last step; a step without references must not reuse
    them."""
    native, python = pair(linear())
    x = np.array([0.3, 0.0, -0.2])
    for kw in ({"x_ref": [0.4, 0.0, 0.0]}, {}, {"u_ref": [0.1, -0.1]}, {}):
        assert_same(native.step(x, **kw), python.step(x, **kw))


def test_a_step_the_native_call_does_not_accept_goes_through_the_python_step():
    """With one interior-point iteration the default start cannot converge: the Python step retries and
    falls back, exactly as without the native call."""
    native, python = pair(linear(), solver_options={"max_iter": 1})
    x = np.array([0.3, 0.0, -0.2])
    for _ in range(3):
        a, b = native.step(x), python.step(x)
        assert a.fallback and a.fallback == b.fallback
        np.testing.assert_array_equal(a.u, b.u)
        x = linear().step(x, a.u, np.zeros(1))


def test_an_active_hard_row_at_stage_0_holds_on_the_native_step():
    native, python = pair(linear())
    x = np.array([1.2, 0.2, 0.0])  # C x = 1.3 > h: the row needs the inputs
    a, b = native.step(x), python.step(x)
    assert_same(a, b)
    row = C @ x + D @ a.u + F @ np.zeros(1) - H
    assert row.max() <= 0.0


def test_a_first_input_above_a_hard_row_is_left_to_the_python_step():
    """The native call accepts u_0 only inside stage 0's hard rows. The interior point keeps hard rows
    strictly, so here the call's list of hard rows is pointed at a soft row that stage 0 breaks (no input can
    meet it: its slack is active): the call returns 1, and the step is the Python step's."""
    model = LinearModel(A, B, TS, [-2.0, -2.0], [2.0, 2.0], C=[[1.0, 0.5, 0.0], [0.0, 0.0, 0.0]],
                        D=[[0.2, -0.1], [1.0, 0.0]], h=[0.8, 5.0], soft_constraints=[True, False])
    native, python = pair(model)
    ns = native._native
    x = np.array([1.6, 0.2, 0.0])  # row 0: 1.7 + (0.2, -0.1) u > 0.8 for every u in the box
    ns.load(x, np.zeros((N, 0)), native.qp.zero_references, (model.u_lb, model.u_ub))
    assert ns.run() == 0  # (the hard row u_0 <= 5 holds)
    assert list(ns._hard) == [1]
    ns._hard[0] = 0  # (the call's copy of the hard-row indices)
    assert ns.run() == 1
    a, b = native.step(x), python.step(x)
    assert_same(a, b)
    assert a.slack_max > 0.0


def test_a_native_solve_over_the_time_limit_falls_back_without_solving_again():
    """A solve longer than time_limit counts as failed, as in the Python step: the fallback is applied at
    once, and the QP is not solved a second time in Python."""
    native, python = pair(linear(), time_limit=1e-12)
    python_solves = []
    solve = native.backend.solve
    native.backend.solve = lambda *a, **k: python_solves.append(1) or solve(*a, **k)
    x = np.array([0.3, 0.0, -0.2])
    a, b = native.step(x), python.step(x)
    assert a.status.startswith("time_limit (") and b.status.startswith("time_limit (")
    assert a.fallback.split(" (")[0] == b.fallback.split(" (")[0] == "LQR law"
    np.testing.assert_array_equal(a.u, b.u)
    assert python_solves == []
    # with references (the one call takes them, the fallback's LQR law is around them): the same input
    u_plain = a.u
    for ctrl in (native, python):
        ctrl.reset()
    kw = dict(x_ref=np.array([0.5, 0.1, 0.0]), u_ref=np.array([0.3, -0.2]))
    a, b = native.step(x, **kw), python.step(x, **kw)
    assert a.fallback.split(" (")[0] == b.fallback.split(" (")[0] == "LQR law"
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)
    assert not np.allclose(a.u, u_plain) and python_solves == []


def test_a_time_limit_set_between_steps_is_validated_and_taken_by_the_one_call():
    """``time_limit`` is checked when set (the error names it; the limit stays as it was), and the one call
    (which builds the accepted step's Plan itself) hands a step over the new limit back for the fallback."""
    native, python = pair(linear())
    counting = native._step_call = CountingCall(native._step_call)
    for bad in (-1.0, 0.0, float("nan"), "fast"):
        with pytest.raises(ConfigurationError, match="time_limit"):
            native.time_limit = bad
        assert native.time_limit is None
    x = np.array([0.3, 0.0, -0.2])
    for limit in (1e-12, None, 1e-12):
        native.time_limit = python.time_limit = limit
        a, b = native.step(x), python.step(x)
        assert bool(a.fallback) == bool(b.fallback) == (limit is not None)
        if limit is None:
            assert_same(a, b)
        x = native.model.step(x, a.u, np.zeros(1))
    assert counting.returned == ["parts", "plan", "parts"]


def test_native_step_true_names_why_it_is_not_possible():
    with pytest.raises(ConfigurationError, match="evaluation='numpy'"):
        LTVMPC(linear(), horizon=5, solver="riccati", evaluation="numpy", native_step=True)
    with pytest.raises(ConfigurationError, match="solver 'clarabel' is not 'riccati'"):
        LTVMPC(linear(), horizon=5, solver="clarabel", native_step=True)
    with pytest.raises(ConfigurationError, match="iterations=2"):
        LTVMPC(linear(), horizon=5, solver="riccati", iterations=2, native_step=True)
    with pytest.raises(ConfigurationError, match="native_step must be None, True or False"):
        LTVMPC(linear(), horizon=5, solver="riccati", native_step="yes")
    assert LTVMPC(linear(), horizon=5, solver="riccati").native_step  # the default when possible
    assert not LTVMPC(linear(), horizon=5, solver="clarabel").native_step


def test_the_native_steps_times_split_the_interior_point_from_the_rest():
    native, _ = pair(linear())
    plan = native.step(np.array([0.3, 0.0, -0.2]))
    t = plan.times
    assert t["solve"] > 0.0 and t["assemble"] > 0.0 and t["linearize"] == 0.0
    assert t["solve"] + t["assemble"] <= t["total"]


@pytest.mark.parametrize("evaluation", ["compiled", "jit"])
def test_the_native_step_of_a_compiled_model_gives_the_python_steps_plans(evaluation):
    """The paper's UAM (relinearised at every step by the compiled stage function) in closed loop with a tilt
    reference that moves and the wind forecast: the native step's plans are the Python step's."""
    from ltvmpc.uam import uam_controller
    if evaluation == "jit" and __import__("ltvmpc.native", fromlist=["c_compiler"]).c_compiler() is None:
        pytest.skip("evaluation='jit' needs a C compiler")
    native = uam_controller(2, solver="riccati", evaluation=evaluation)
    python = uam_controller(2, solver="riccati", evaluation=evaluation, native_step=False)
    assert native.native_step and not python.native_step
    model = native.model
    x = np.array([np.deg2rad(20.0), 0.0])
    for k in range(40):
        x_ref = np.array([np.deg2rad(2.0) * np.sin(0.3 * k), 0.0])
        d = np.full((native.N, 1), 2.0 + 0.5 * np.sin(0.1 * k))
        a, b = native.step(x, d, x_ref=x_ref), python.step(x, d, x_ref=x_ref)
        assert_same(a, b)
        x = model.step(x, a.u, d[0])


def test_the_native_step_shifts_the_python_steps_plans_and_starts_again_after_a_reset():
    """With evaluation='jit' the call shifts the last plan itself. A plan made in Python (here the fallback of
    a solve over the time limit, whose trajectory the next steps linearise along) and a reset must reach it:
    the plans stay the Python step's."""
    from ltvmpc.uam import uam_controller
    if __import__("ltvmpc.native", fromlist=["c_compiler"]).c_compiler() is None:
        pytest.skip("evaluation='jit' needs a C compiler")
    native = uam_controller(2, solver="riccati", evaluation="jit")
    python = uam_controller(2, solver="riccati", evaluation="jit", native_step=False)
    assert native._native.shifts
    model = native.model
    x = np.array([np.deg2rad(15.0), 0.0])
    fallbacks = 0
    for k in range(14):
        for ctrl in (native, python):
            ctrl.time_limit = 1e-12 if k in (3, 4, 9) else None
            if k == 7:
                ctrl.reset()
        d = np.full((native.N, 1), 2.0)
        a, b = native.step(x, d), python.step(x, d)
        assert bool(a.fallback) == bool(b.fallback) == (k in (3, 4, 9))
        fallbacks += bool(a.fallback)
        for name in ("u", "U", "X"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-9,
                                       err_msg=f"{name} at step {k}")
        x = model.step(x, a.u, d[0])
    assert fallbacks == 3


class CountingCall:
    """Stands in for a controller's ``StepCall`` and records what it returned: "plan" for a Plan, "parts" for
    an accepted step over the time limit, else the return code or None."""

    def __init__(self, call):
        self.call, self.returned = call, []

    def __call__(self, t0, x, d=None, *refs):  # (refs: x_ref, u_ref, u_prev)
        out = self.call(t0, x, d, *refs)
        self.returned.append("plan" if type(out) is Plan else "parts" if type(out) is tuple else out)
        return out


class _Sub(np.ndarray):
    """A NumPy array subclass (the one call reads it through the buffer protocol)."""


def test_a_step_without_references_is_one_call_for_every_form_of_its_arguments():
    """x and the forecast as float64 arrays take the one-call step (NumPy arrays read from their fields,
    read-only ones too, and subclasses through the buffer protocol); any other form (a list, a scalar, another
    dtype or byte order, an unaligned array, a strided view) is left to the Python validation. Every plan is the Python
    step's, and its arrays are its own: the next steps leave them as they were."""
    native, python = pair(linear())
    counting = native._step_call = CountingCall(native._step_call)
    x = np.array([0.3, 0.0, -0.2])
    d_held, d_stages = np.array([0.4]), np.linspace(-0.5, 0.5, N)[:, None]
    frozen = x.copy()
    frozen.flags.writeable = False
    unaligned = np.frombuffer(b"\0" + x.tobytes(), dtype=np.float64, offset=1)
    assert not unaligned.flags.aligned
    one_call = [(x, None), (x, d_held), (x, d_stages), (x.copy(), d_stages.copy()), (frozen, d_held),
                (x.view(_Sub), d_stages.view(_Sub))]
    other = [(x.tolist(), None), (x, 0.4), (x, [0.4]), (x.astype(np.float32), None), (x, d_stages.tolist()),
             (np.array([[0.3, 9.0], [0.0, 9.0], [-0.2, 9.0]])[:, 0], None), (x, np.repeat(d_stages, 2, 1)[:, :1]),
             (x.astype(">f8"), None), (x, d_stages.astype(">f8")), (unaligned, None)]
    plans = []
    for xi, di in one_call + other:
        plans.append(native.step(xi, di))
        assert_same(plans[-1], python.step(xi, di))
    assert counting.returned == ["plan"] * len(one_call) + [None] * len(other)
    first = native.step(x, d_stages)
    kept = first.u.copy(), first.X.copy(), first.U.copy()
    native.step(-x, -d_stages)
    for a, b in zip((first.u, first.X, first.U), kept):
        np.testing.assert_array_equal(a, b)


def test_a_step_with_references_is_one_call_for_every_form_they_take():
    """x_ref held or per stage, u_ref held or per stage and u_prev (float64 arrays), with or without a
    forecast, take the one call too; a list, another dtype or a strided view go through the Python
    validation. The references change at every step, and a step without them afterwards has zero references
    again. Every plan is the Python step's."""
    native, python = pair(linear())
    counting = native._step_call = CountingCall(native._step_call)
    x = np.array([0.3, 0.0, -0.2])
    d = np.linspace(-0.5, 0.5, N)[:, None]
    xr, ur = np.array([0.4, 0.1, 0.0]), np.array([0.05, -0.02])
    XR = np.outer(np.linspace(0.0, 1.0, N + 1), xr)
    UR = np.outer(np.linspace(1.0, 0.0, N), ur)
    one_call = [dict(x_ref=xr), dict(x_ref=XR), dict(u_ref=ur), dict(u_ref=UR), dict(x_ref=XR, u_ref=ur),
                dict(x_ref=-xr, u_ref=UR), dict(x_ref=xr, u_prev=ur), dict(u_prev=-ur), {}]
    other = [dict(x_ref=xr.tolist()), dict(u_ref=ur.astype(np.float32)), dict(x_ref=np.repeat(XR, 2, axis=1)[:, ::2]),
             dict(u_prev=ur.tolist())]
    for k, kw in enumerate(one_call + other):
        di = d * (1.0 + 0.1 * k) if k % 2 else None
        assert_same(native.step(x, di, **kw), python.step(x, di, **kw))
        x = native.model.step(x, native._plan.u, np.zeros(1) if di is None else di[0])
    # (a list, float32, a strided view: the call hands them back)
    assert counting.returned == ["plan"] * len(one_call) + [None] * len(other)


def test_the_first_step_with_an_input_reference_shifts_it_as_the_python_step():
    """With evaluation='jit' and no previous plan, the call linearises along x held and u_ref: the one call
    writes u_ref before it (a reset, then steps with references that change)."""
    from ltvmpc.uam import uam_controller
    if __import__("ltvmpc.native", fromlist=["c_compiler"]).c_compiler() is None:
        pytest.skip("evaluation='jit' needs a C compiler")
    native = uam_controller(2, solver="riccati", evaluation="jit")
    python = uam_controller(2, solver="riccati", evaluation="jit", native_step=False)
    counting = native._step_call = CountingCall(native._step_call)
    x = np.array([np.deg2rad(10.0), 0.0])
    d = np.full((native.N, 1), 2.0)
    for k in range(6):
        if k == 3:
            native.reset()
            python.reset()
        u_ref = np.array([0.2 + 0.05 * k, 0.0, -0.1]) if k % 3 == 0 else np.tile([0.1, 0.0, 0.0], (native.N, 1))
        x_ref = np.array([np.deg2rad(1.0) * k, 0.0])
        a, b = native.step(x, d, x_ref=x_ref, u_ref=u_ref), python.step(x, d, x_ref=x_ref, u_ref=u_ref)
        assert_same(a, b)
        x = native.model.step(x, a.u, d[0])
    assert counting.returned == ["plan"] * 6


def test_bad_arguments_raise_the_same_errors_and_leave_the_next_step_as_the_python_steps():
    from ltvmpc import NonFiniteError, ShapeError
    native, python = pair(linear())
    x = np.array([0.3, 0.0, -0.2])
    for bad_x, bad_d, error in ((np.array([np.nan, 0.0, 0.0]), None, NonFiniteError),
                                (x, np.full(N, np.inf)[:, None], NonFiniteError),
                                (x, np.array([np.inf]), NonFiniteError),
                                (np.zeros(4), None, ShapeError), (x, np.zeros((N + 1, 1)), ShapeError),
                                (x, np.zeros((N, 2)), ShapeError)):
        for ctrl in (native, python):
            with pytest.raises(error):
                ctrl.step(bad_x, bad_d)
        assert_same(native.step(x, np.array([0.2])), python.step(x, np.array([0.2])))
    # bad references, after a step with good ones: the error names them, and the next step has none
    for refs, error, name in ((dict(x_ref=np.array([np.nan, 0.0, 0.0])), NonFiniteError, "x_ref"),
                              (dict(u_ref=np.full((N, 2), np.inf)), NonFiniteError, "u_ref"),
                              (dict(x_ref=np.zeros((N, 3))), ShapeError, "x_ref"),
                              (dict(u_ref=np.zeros(3)), ShapeError, "u_ref"),
                              (dict(u_prev=np.zeros((1, 2))), ShapeError, "u_prev"),
                              (dict(x_ref=np.ones(3), u_prev=np.array([0.0, np.nan])), NonFiniteError, "u_prev")):
        assert_same(native.step(x, x_ref=np.ones(3)), python.step(x, x_ref=np.ones(3)))
        for ctrl in (native, python):
            with pytest.raises(error, match=name):
                ctrl.step(x, np.array([0.2]), **refs)
        assert_same(native.step(x), python.step(x))


def test_a_step_the_one_call_does_not_accept_is_not_solved_natively_twice():
    native, python = pair(linear(), solver_options={"max_iter": 1})
    counting = native._step_call = CountingCall(native._step_call)
    runs = []
    run = native._native.run
    native._native.run = lambda: runs.append(1) or run()
    x = np.array([0.3, 0.0, -0.2])
    a, b = native.step(x), python.step(x)
    assert a.fallback and a.fallback == b.fallback
    assert counting.returned == [2] and runs == []  # (2: not solved from the default start)


@pytest.mark.parametrize("evaluation", ["constant", "jit"])
def test_the_native_calls_working_set_is_every_array_it_addresses_and_lies_in_one_arena(evaluation):
    """Every address the native call is given (its address tables, the stage map's pointer table, the stage
    function's argument and result pointers) points into an array of ``working_set()``, and every one of
    those arrays but the stage function's own buffers lies in the stage map's arena: a step that starts with
    cold caches reads consecutive memory. The plans stay the Python step's."""
    from ltvmpc.uam import uam_controller
    if evaluation == "jit":
        if __import__("ltvmpc.native", fromlist=["c_compiler"]).c_compiler() is None:
            pytest.skip("evaluation='jit' needs a C compiler")
        native = uam_controller(2, solver="riccati", evaluation="jit")
        python = uam_controller(2, solver="riccati", evaluation="jit", native_step=False)
        x, d = np.array([np.deg2rad(20.0), 0.0]), np.full((native.N, 1), 2.0)
    else:
        native, python = pair(linear())
        x, d = np.array([0.3, 0.0, -0.2]), np.zeros((N, 1))
    ns, sm = native._native, native.backend.stage_map(native.qp.assemble(native.qp.zero_stage_data()))
    arrays = ns.working_set()
    spans = [(a.__array_interface__["data"][0], a.nbytes) for a in arrays]
    inside = lambda p: any(lo <= p < lo + n for lo, n in spans)
    table = [int(p) for p in ns._addresses] + [int(p) for i, p in enumerate(ns._sp) if i != 15]
    table += [int(p) for p in sm._ext_ptrs]
    if ns._entry is not None:
        table += [int(ns._entry.argp[0]), int(ns._entry.resp[0])]
    assert table and all(inside(p) for p in table)
    own = {(b.__array_interface__["data"][0], b.nbytes) for b in ([ns._fn.arg, ns._fn.res] if ns._fn else [])}
    assert all(sm.arena.owns(a) for a in arrays if (a.__array_interface__["data"][0], a.nbytes) not in own)
    for _ in range(3):
        a, b = native.step(x, d), python.step(x, d)
        assert_same(a, b)
        x = native.model.step(x, a.u, d[0])


def test_warm_leaves_every_later_plan_as_it_would_have_been():
    """LTVMPC.warm() runs the one call on the last step's data and puts back the plan to shift: with warm()
    before the first step, between steps with and without moving references, after a fallback (a solve over
    the time limit, also during warm() itself) and after a reset, every plan is exactly that of an identical
    controller that is never warmed."""
    from ltvmpc.uam import uam_controller
    if __import__("ltvmpc.native", fromlist=["c_compiler"]).c_compiler() is None:
        pytest.skip("evaluation='jit' needs a C compiler")
    warmed = uam_controller(2, solver="riccati", evaluation="jit")
    plain = uam_controller(2, solver="riccati", evaluation="jit")
    assert warmed.can_warm and warmed._native.shifts
    model = warmed.model
    x = np.array([np.deg2rad(18.0), 0.0])
    warmed.warm()  # (before any step: the data are zeros)
    fallbacks = 0
    for k in range(30):
        for ctrl in (warmed, plain):
            ctrl.time_limit = 1e-12 if k in (6, 7) else None
            if k == 15:
                ctrl.reset()
        if k % 3 != 2 or k in (6, 7, 15):
            warmed.warm()
        d = np.full((warmed.N, 1), 2.0 + 0.3 * np.sin(0.2 * k))
        refs = {"x_ref": np.array([np.deg2rad(3.0) * np.sin(0.4 * k), 0.0])} if 10 <= k < 22 else {}
        a, b = warmed.step(x, d, **refs), plain.step(x, d, **refs)
        fallbacks += bool(a.fallback)
        same = lambda s, t: s.split(" (")[0] == t.split(" (")[0]  # (a fallback's text holds the solve's time)
        assert same(a.fallback, b.fallback) and same(a.status, b.status), k
        for name in ("u", "U", "X"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), f"{name} at step {k}"
        assert np.array_equal([a.objective], [b.objective], equal_nan=True), k  # (a fallback's: NaN)
        assert a.solver_iterations == b.solver_iterations, k
        x = model.step(x, a.u, d[0])
    assert fallbacks == 2


def test_warm_on_a_linear_model_and_where_it_is_not_available():
    """A LinearModel's one-call step warms too (its plans unchanged); a controller whose step is not one
    native call says so in can_warm, and warm() raises ConfigurationError naming its settings."""
    native, _ = pair(linear())
    twin, _ = pair(linear())
    x = np.array([0.5, -0.2, 0.1])
    for k in range(8):
        native.warm()
        a, b = native.step(x, x_ref=[0.1 * k, 0.0, 0.0]), twin.step(x, x_ref=[0.1 * k, 0.0, 0.0])
        assert np.array_equal(a.u, b.u) and np.array_equal(a.X, b.X)
        x = 0.9 * a.X[1]
    for ctrl in (LTVMPC(linear(), horizon=N, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1], solver="clarabel"),
                 LTVMPC(linear(), horizon=N, Q=[5.0, 1.0, 1.0], R=[0.1, 0.1], solver="riccati", native_step=False)):
        assert not ctrl.can_warm
        with pytest.raises(ConfigurationError, match=r"warm\(\) needs a step that is one native call.*solver="):
            ctrl.warm()
