"""Issue 33, items 4, 6, 8 and 11: a model's sizes, names and bounds are checked when it is built, its arrays
are its own, the construction self-checks sample inside one-sided bounds, and the native-code build turns a
``$CC`` with arguments or naming no program, a read-only cache and a folder in a library's place into working
builds or clear :class:`~ltvmpc.ConfigurationError`s."""

import contextlib
import os
import shutil
import stat
import tempfile
from pathlib import Path

import numpy as np
import pytest

from ltvmpc import LTVMPC, ConfigurationError, LinearModel, Model, ShapeError
from ltvmpc.models.checks import check_model
from ltvmpc.native import c_compiler, library_path, load_library

RICCATI_C = Path(__file__).resolve().parents[1] / "ltvmpc" / "solvers" / "riccati_ipm.c"
FLAGS = ("-O1", "-DNX=2", "-DNU=1")
#: the compiler found on the path, without $CC (None: the native tests are skipped)
SYSTEM_CC = shutil.which("gcc") or shutil.which("cc")
needs_cc = pytest.mark.skipif(SYSTEM_CC is None, reason="needs a C compiler")


class Scalar(Model):
    """``x+ = 0.9 x + 0.1 u`` with its own discrete step (and the same step symbolically)."""

    def __init__(self, **kw):
        super().__init__(**{"nx": 1, "nu": 1, "nd": 0, "ts": 0.1, "u_lb": [-1.0], "u_ub": [1.0], **kw})

    def step(self, x, u, d):
        return 0.9 * np.asarray(x, float) + 0.1 * np.asarray(u, float)

    def step_symbolic(self, x, u, d, ops):
        return [0.9 * x[0] + 0.1 * u[0]]


def double_integrator(A=None, B=None, u_lb=(-4.0,), u_ub=(4.0,), x_lb=(-1.0, -1.0), x_ub=(1.0, 1.0)):
    A = np.array([[1.0, 0.1], [0.0, 1.0]]) if A is None else A
    B = np.array([[0.005], [0.1]]) if B is None else B
    return LinearModel(A, B, 0.1, u_lb, u_ub, x_lb=x_lb, x_ub=x_ub, soft_state_bounds=False)


# ------------------------------------------------------------------------------------------- item 4: bounds
@pytest.mark.parametrize("lb, ub", [(np.inf, np.inf), (-np.inf, -np.inf), (np.inf, 5.0), (2.0, 1.0)])
@pytest.mark.parametrize("kind", ["Model", "LinearModel"])
def test_input_bounds_that_admit_no_finite_input_are_refused_naming_the_input(kind, lb, ub):
    lbs, ubs = [-1.0, lb], [1.0, ub]
    with pytest.raises(ConfigurationError, match=r"input 1 \('tau'\) has u_lb\[1\] = .*u_ub\[1\] = ") as err:
        if kind == "Model":
            Scalar(nu=2, u_lb=lbs, u_ub=ubs, input_names=["thrust", "tau"])
        else:
            LinearModel(np.eye(2), np.eye(2), 0.1, lbs, ubs, input_names=["thrust", "tau"])
    assert f"{lb:g}" in str(err.value) and f"{ub:g}" in str(err.value)


@pytest.mark.parametrize("lb, ub", [(np.inf, np.inf), (-np.inf, -np.inf), (3.0, -3.0)])
def test_state_bounds_that_admit_no_finite_state_are_refused_naming_the_state(lb, ub):
    with pytest.raises(ConfigurationError, match=r"state 0 \('p'\) has x_lb\[0\] = "):
        Scalar(x_lb=[lb], x_ub=[ub], state_names=["p"])


def test_one_sided_and_absent_input_bounds_still_work_and_give_finite_inputs():
    """``u >= 0`` with no upper bound and an unbounded input are valid models; the plan's input is finite and
    in the box."""
    for u_lb, u_ub in (([0.0], [np.inf]), ([-np.inf], [np.inf]), ([-np.inf], [0.5])):
        ctrl = LTVMPC(Scalar(u_lb=u_lb, u_ub=u_ub), horizon=5, evaluation="numpy")
        for x in ([1.0], [-1.0]):
            u = ctrl.step(x).u
            assert np.isfinite(u).all() and u_lb[0] - 1e-7 <= u[0] <= u_ub[0] + 1e-7


# ------------------------------------------------------------------------------------------- item 6: copies
def test_a_linear_model_and_its_controller_ignore_the_callers_buffers_changed_afterwards():
    """The buffers passed to LinearModel are overwritten after the controller is built: its fallback (the first
    step's QP is infeasible: a hard state bound no input can meet) and its plans stay those of the model as
    built, with |u| <= 4 (before the fix the fallback applied u = -44)."""
    bufs = dict(A=np.array([[1.0, 0.1], [0.0, 1.0]]), B=np.array([[0.005], [0.1]]), u_lb=np.array([-4.0]),
                u_ub=np.array([4.0]), x_lb=np.array([-1.0, -1.0]), x_ub=np.array([1.0, 1.0]))
    kept = {k: v.copy() for k, v in bufs.items()}
    model = double_integrator(**bufs)
    ctrl = LTVMPC(model, horizon=10, Q=np.diag([100.0, 1.0]), evaluation="numpy")
    fresh = LTVMPC(double_integrator(**kept), horizon=10, Q=np.diag([100.0, 1.0]), evaluation="numpy")
    bufs["A"][:] = [[1.0, 1.0], [0.0, 1.0]]
    bufs["B"][:] = 10.0
    bufs["u_lb"][:], bufs["u_ub"][:] = -100.0, 100.0
    bufs["x_lb"][:], bufs["x_ub"][:] = -50.0, 50.0
    for name in ("A", "B", "u_lb", "u_ub", "x_lb", "x_ub"):
        np.testing.assert_array_equal(getattr(model, name), kept[name], err_msg=name)
    fell_back = 0
    for x in ([3.0, 5.0], [0.5, 0.0], [3.0, 5.0], [0.5, 0.2]):
        plan, want = ctrl.step(x), fresh.step(x)
        fell_back += bool(plan.fallback)
        assert -4.0 - 1e-9 <= plan.u[0] <= 4.0 + 1e-9, (x, plan.u, plan.fallback)
        np.testing.assert_allclose(plan.u, want.u, rtol=0, atol=1e-9)
    assert fell_back >= 1  # (the case this test is about: the first step falls back)


def test_every_linear_model_matrix_is_copied():
    A, B, c, E = np.eye(2), np.ones((2, 1)), np.array([0.1, 0.2]), np.ones((2, 1))
    C, D, h, F = np.array([[1.0, 0.0]]), np.array([[1.0]]), np.array([2.0]), np.array([[0.5]])
    model = LinearModel(A, B, 0.1, [-1.0], [1.0], c=c, E=E, C=C, D=D, h=h, F=F)
    x, u, d = np.array([0.3, -0.2]), np.array([0.4]), np.array([0.7])
    step, rows = model.step(x, u, d), model.constraints(x, u, d)
    for a in (A, B, c, E, C, D, h, F):
        a[...] = 99.0
    np.testing.assert_array_equal(model.step(x, u, d), step)
    np.testing.assert_array_equal(model.constraints(x, u, d), rows)


def test_a_models_bounds_and_operating_point_are_copied():
    u_lb, u_ub, x_lb, x_ub = np.array([-1.0]), np.array([1.0]), np.array([-2.0]), np.array([2.0])
    x_op, u_op = np.array([0.5]), np.array([0.05])
    model = Scalar(u_lb=u_lb, u_ub=u_ub, x_lb=x_lb, x_ub=x_ub, operating_point=(x_op, u_op))
    for a in (u_lb, u_ub, x_lb, x_ub, x_op, u_op):
        a *= 30.0
    assert (model.u_lb.tolist(), model.u_ub.tolist(), model.x_lb.tolist(), model.x_ub.tolist()) == \
        ([-1.0], [1.0], [-2.0], [2.0])
    assert [v.tolist() for v in model.operating_point[:2]] == [[0.5], [0.05]]


# ------------------------------------------------------------------------------ item 8: one-sided sampling
class OneSided(Model):
    """``x+ = x + 0.1 (u - 3)`` with ``x >= 2`` (``side="above"``) or ``x <= -5``, and ``u >= 3``, each without the
    other bound; with ``strict``, its step is NaN outside its bounds (a model defined only there)."""

    def __init__(self, side, strict=False):
        self.side, self.strict = side, strict
        kw = {"x_lb": [2.0]} if side == "above" else {"x_ub": [-5.0]}
        super().__init__(nx=1, nu=1, nd=0, ts=0.1, u_lb=[3.0], u_ub=[np.inf], **kw)

    def step(self, x, u, d):
        x, u = np.asarray(x, float), np.asarray(u, float)
        if self.strict and not ((x >= self.x_lb).all() and (x <= self.x_ub).all() and (u >= self.u_lb).all()):
            return np.full(1, np.nan)
        return x + 0.1 * (u - 3.0)

    def step_symbolic(self, x, u, d, ops):
        return [x[0] + 0.1 * (u[0] - 3.0)]


@pytest.mark.parametrize("side", ["above", "below"])
@pytest.mark.parametrize("evaluation", ["compiled", "numpy"])
def test_a_model_with_one_sided_bounds_builds_a_controller(side, evaluation):
    """x >= 2 (or x <= -5) and u >= 3, each without the other bound, with the model's own step: the compiled
    evaluation's self-check samples inside them (before the fix it crashed with NumPy's 'high - low < 0')."""
    ctrl = LTVMPC(OneSided(side), horizon=5, evaluation=evaluation)
    plan = ctrl.step([3.0] if side == "above" else [-6.0])
    assert np.isfinite(plan.u).all() and plan.u[0] >= 3.0 - 1e-7


@pytest.mark.parametrize("side", ["above", "below"])
def test_the_model_check_samples_inside_one_sided_bounds(side):
    """A model defined only inside its bounds passes the construction check from the default centre, the origin
    (before the fix its inputs were sampled from [1.5, 2.5], below u >= 3, and the check reported NaN)."""
    check_model(OneSided(side, strict=True))


def test_sample_box_stays_inside_one_sided_bounds():
    from ltvmpc.models.checks import sample_box
    rng = np.random.default_rng(0)
    lo = np.array([2.0, -np.inf, -np.inf, 1e6, -3.0])
    hi = np.array([np.inf, -5.0, np.inf, np.inf, 4.0])
    pts = sample_box(rng, lo, hi, np.zeros(5), count=200)
    assert pts.shape == (200, 5) and (pts >= lo).all() and (pts <= hi).all()
    assert np.ptp(pts, axis=0).min() > 0.1  # (each coordinate is spread, not pinned at a bound)
    one = sample_box(rng, lo, hi, np.zeros(5))
    assert one.shape == (5,) and (one >= lo).all() and (one <= hi).all()


# ---------------------------------------------------------------------------- item 11: sizes and names
@pytest.mark.parametrize("arg, value", [("nx", 2.7), ("nx", "2"), ("nx", -1), ("nx", 0), ("nx", True),
                                        ("nx", None), ("nu", 0), ("nu", 1.0), ("nu", False), ("nd", -1),
                                        ("nd", 2.0), ("nd", "0")])
def test_bad_sizes_are_refused_naming_the_argument(arg, value):
    kw = {"nx": 2, "nu": 1, "nd": 0, arg: value}
    with pytest.raises(ConfigurationError, match=rf"^{arg} \(number of .*got {value!r}"):
        Model(ts=0.1, u_lb=[-1.0], u_ub=[1.0], **kw)


def test_numpy_integer_sizes_are_accepted():
    m = Model(nx=np.int64(2), nu=np.int32(1), nd=np.uint8(0), ts=0.1, u_lb=[-1.0], u_ub=[1.0])
    assert (m.nx, m.nu, m.nd) == (2, 1, 0) and all(type(v) is int for v in (m.nx, m.nu, m.nd))


@pytest.mark.parametrize("arg, value, size", [("state_names", ["a"], "nx = 2"), ("state_names", ["a", "b", "c"], "nx = 2"),
                                              ("state_names", [], "nx = 2"), ("input_names", ["u", "v"], "nu = 1")])
def test_name_lists_of_the_wrong_length_are_refused_naming_the_expected_length(arg, value, size):
    with pytest.raises(ShapeError, match=rf"{arg} must have {size} entries, got {len(value)}"):
        Model(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-1.0], u_ub=[1.0], **{arg: value})


@pytest.mark.parametrize("arg, value", [("state_names", "pq"), ("input_names", "u"), ("state_names", ["p", 3]),
                                        ("constraint_names", "row")])
def test_a_string_or_a_non_string_name_is_refused(arg, value):
    with pytest.raises(ConfigurationError, match=arg):
        Model(nx=2, nu=1, nd=0, ts=0.1, u_lb=[-1.0], u_ub=[1.0], **{arg: value})


# ------------------------------------------------------------------------------------ item 11: the compiler
@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("LTVMPC_CACHE", str(d))
    return d


@needs_cc
def test_cc_with_arguments_is_split_as_a_shell_would(cache, monkeypatch):
    """``CC="<compiler> -std=gnu99"``: libraries build (riccati specialised, jit), keyed apart from the plain
    compiler's (the arguments change the code)."""
    import cartpole
    import ltvmpc.solvers.riccati_lib as riccati_lib
    plain = library_path(RICCATI_C, "t", FLAGS, SYSTEM_CC)
    monkeypatch.setenv("CC", f"{SYSTEM_CC} -std=gnu99")
    assert c_compiler() == f"{SYSTEM_CC} -std=gnu99"
    assert library_path(RICCATI_C, "t", FLAGS, c_compiler()) != plain
    lib = load_library(RICCATI_C, "t", FLAGS, "test")
    assert lib.ltvmpc_riccati_memsize is not None
    monkeypatch.setattr(riccati_lib, "LIBRARIES", {})  # (no library of this size loaded in this process yet)
    ctrl = LTVMPC(cartpole.CartPole(), horizon=10, solver="riccati", evaluation="jit")
    assert ctrl.backend.library == "specialised"
    assert np.isfinite(ctrl.step([0.0, 0.0, 0.1, 0.0]).u).all()


@pytest.mark.parametrize("cc", ["/nonexistent/bin/gcc", "no-such-compiler-ltvmpc -O2", "gcc '-O2"])
def test_a_cc_naming_no_program_is_a_clear_error_for_jit_and_the_installed_library_for_riccati(cache, monkeypatch, cc):
    import cartpole
    from ltvmpc.solvers.riccati import installed_library_path
    monkeypatch.setenv("CC", cc)
    assert c_compiler() is None
    with pytest.raises(ConfigurationError, match=r"evaluation='jit' needs a C compiler: CC="):
        LTVMPC(cartpole.CartPole(), horizon=10, evaluation="jit")
    with pytest.raises(ConfigurationError, match=r"specialize=True needs a C compiler: CC="):
        LTVMPC(cartpole.CartPole(), horizon=10, solver="riccati", solver_options={"specialize": True})
    if installed_library_path() is None:
        pytest.skip("this installation has no generic riccati library")
    ctrl = LTVMPC(cartpole.CartPole(), horizon=10, solver="riccati")
    assert ctrl.backend.library == "installed"
    assert np.isfinite(ctrl.step([0.0, 0.0, 0.1, 0.0]).u).all()


# ------------------------------------------------------------------------------- item 11: the cache folder
@contextlib.contextmanager
def _without_root():
    """The block runs without root's power to write into read-only folders (as ``nobody``) when this process is
    root; otherwise it runs as is."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        yield
        return
    os.seteuid(65534)
    try:
        yield
    finally:
        os.seteuid(0)


@pytest.fixture
def open_cache(monkeypatch):
    """A cache folder that user ``nobody`` can reach (pytest's tmp_path is private to root)."""
    base = Path(tempfile.mkdtemp(prefix="ltvmpc-ro-"))
    os.chmod(base, 0o755)
    d = base / "cache"
    monkeypatch.setenv("LTVMPC_CACHE", str(d))
    yield d
    if d.exists():
        os.chmod(d, 0o700)
    shutil.rmtree(base)


@needs_cc
def test_a_read_only_cache_serves_its_libraries_and_gives_a_clear_error_for_a_missing_one(open_cache, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    so = library_path(RICCATI_C, "t", FLAGS, c_compiler())
    load_library(RICCATI_C, "t", FLAGS, "test")  # built while the folder is writable
    for path in (so, so.with_name(so.name + ".sha256")):  # (readable by nobody, for _without_root; still trusted)
        os.chmod(path, 0o755)
    os.chmod(open_cache, 0o555)
    with _without_root():
        assert load_library(RICCATI_C, "t", FLAGS, "test").ltvmpc_riccati_memsize is not None
        with pytest.raises(ConfigurationError, match=r"solver 'x': cannot write the library .* into the "
                                                     r"native-code cache folder .*chmod u\+w"):
            load_library(RICCATI_C, "t", ("-O1", "-DNX=3", "-DNU=1"), "solver 'x'")


@needs_cc
def test_an_empty_folder_in_a_librarys_place_is_removed_and_a_full_one_named(cache, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    cache.mkdir(mode=0o700)
    target = library_path(RICCATI_C, "t", FLAGS, c_compiler())
    target.mkdir()
    assert load_library(RICCATI_C, "t", FLAGS, "test").ltvmpc_riccati_memsize is not None
    assert stat.S_ISREG(os.lstat(target).st_mode)
    other = library_path(RICCATI_C, "t", ("-O1", "-DNX=3", "-DNU=1"), c_compiler())
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(ConfigurationError, match=rf"holds a folder {other}.*rm -r"):
        load_library(RICCATI_C, "t", ("-O1", "-DNX=3", "-DNU=1"), "test")
    assert (other / "notes.txt").read_text() == "mine"  # left alone
    record = target.with_name(target.name + ".sha256")
    record.unlink()
    record.mkdir()  # (a folder in the hash record's place: the library is rebuilt, the folder removed)
    assert load_library(RICCATI_C, "t", FLAGS, "test").ltvmpc_riccati_memsize is not None
    assert stat.S_ISREG(os.lstat(record).st_mode)
