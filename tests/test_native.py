"""Native code is built when a controller is built, into a cache that nobody else can write, and loaded only
when it is the library ltvmpc built; the riccati solver defends itself (options, workspace, divergence)."""

import multiprocessing
import os
import stat
import subprocess
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from ltvmpc import LTVMPC, ConfigurationError, get_backend
from ltvmpc.native import build_library, c_compiler, library_path, load_library

pytestmark = pytest.mark.skipif(c_compiler() is None, reason="needs a C compiler")

RICCATI_C = Path(__file__).resolve().parents[1] / "ltvmpc" / "solvers" / "riccati_ipm.c"
FLAGS = ("-O1", "-DNX=2", "-DNU=1")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("LTVMPC_CACHE", str(d))
    return d


def _planted(tmp_path: Path, marker: Path) -> Path:
    """A shared library whose constructor writes ``marker`` when it is loaded."""
    src = tmp_path / "planted.c"
    src.write_text(textwrap.dedent(f"""
        #include <stdio.h>
        __attribute__((constructor)) static void planted(void) {{
            FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }}
        }}
        long long ltvmpc_riccati_memsize(int N, const int *m) {{ return -1; }}
    """))
    so = tmp_path / "planted.so"
    from ltvmpc.native import compiler_argv
    subprocess.run([*compiler_argv(c_compiler()), "-shared", "-fPIC", str(src), "-o", str(so)], check=True)
    return so


def _memsize(lib) -> int:
    import ctypes
    f = lib.ltvmpc_riccati_memsize
    f.restype = ctypes.c_longlong
    m = (ctypes.c_int * 4)(1, 1, 1, 1)
    return int(f(3, m, 2, 1))  # (the libraries of these tests are built for NX = 2, NU = 1)


def test_cache_folder_is_created_private(cache):
    so = build_library(RICCATI_C, "t", FLAGS)
    assert stat.S_IMODE(os.stat(cache).st_mode) == 0o700
    assert so.parent == cache and stat.S_IMODE(os.stat(so).st_mode) & 0o022 == 0


def test_a_group_writable_cache_is_refused_and_its_planted_library_never_loaded(cache, tmp_path):
    marker = tmp_path / "marker"
    cache.mkdir()
    os.chmod(cache, 0o775)
    target = library_path(RICCATI_C, "t", FLAGS, c_compiler())
    os.replace(_planted(tmp_path, marker), target)
    with pytest.raises(ConfigurationError, match="group or others may write"):
        load_library(RICCATI_C, "t", FLAGS, "solver 'riccati'")
    assert not marker.exists()


def test_a_planted_library_under_the_predicted_name_is_rebuilt_not_loaded(cache, tmp_path):
    """Even with a hash record beside it: the record does not match the planted file."""
    marker = tmp_path / "marker"
    cache.mkdir(mode=0o700)
    target = library_path(RICCATI_C, "t", FLAGS, c_compiler())
    os.replace(_planted(tmp_path, marker), target)
    target.with_name(target.name + ".sha256").write_text("0" * 64 + "\n")
    lib = load_library(RICCATI_C, "t", FLAGS, "solver 'riccati'")
    assert not marker.exists()
    assert _memsize(lib) > 0  # the real solver, not the planted one (which returns -1)


def test_a_corrupt_cached_library_is_rebuilt(cache):
    so = build_library(RICCATI_C, "t", FLAGS)
    good = so.read_bytes()
    so.write_bytes(good[: len(good) // 3])  # truncated
    lib = load_library(RICCATI_C, "t", FLAGS, "solver 'riccati'")
    assert _memsize(lib) > 0 and so.read_bytes() == good


def test_the_cache_key_names_the_compiler_and_the_machine(cache, monkeypatch, tmp_path):
    import ltvmpc.native as native
    base = library_path(RICCATI_C, "t", FLAGS, c_compiler())
    monkeypatch.setattr(native, "machine_identity", lambda: "other-machine")
    assert library_path(RICCATI_C, "t", FLAGS, c_compiler()) != base
    monkeypatch.undo()
    # a library built for this CPU (arch_flags) is never loaded on another CPU of the same host name
    assert native.cpu_identity() in native.machine_identity()
    native.cpu_identity.cache_clear()
    monkeypatch.setattr(native, "cpu_identity", lambda: "model name=another CPU|flags=sse2")
    assert library_path(RICCATI_C, "t", FLAGS, c_compiler()) != base
    monkeypatch.undo()
    monkeypatch.setenv("LTVMPC_CACHE", str(cache))
    wrapper = tmp_path / "cc-wrapper"
    wrapper.write_text(f"#!/bin/sh\nif [ \"$1\" = --version ]; then echo 'othercc 9.9'; exit 0; fi\nexec {c_compiler()} \"$@\"\n")
    wrapper.chmod(0o755)
    assert library_path(RICCATI_C, "t", FLAGS, str(wrapper)) != base


def _build_in_child(cache: str) -> str:
    os.environ["LTVMPC_CACHE"] = cache
    from ltvmpc.native import load_library as load
    lib = load(RICCATI_C, "race", FLAGS, "test")
    return f"{lib._name}:{_memsize(lib)}"


def test_two_threads_and_two_processes_building_at_once_each_get_a_working_library(cache):
    with ThreadPoolExecutor(2) as pool:
        libs = list(pool.map(lambda _: load_library(RICCATI_C, "race_t", FLAGS, "test"), range(2)))
    assert all(_memsize(lib) > 0 for lib in libs)
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        out = pool.map(_build_in_child, [str(cache)] * 2)
    paths = {o.rsplit(":", 1)[0] for o in out}
    assert len(paths) == 1 and all(int(o.rsplit(":", 1)[1]) > 0 for o in out)
    assert not list(cache.glob("*.part"))  # no temporary file left behind


def test_a_failing_compiler_raises_at_construction_with_its_message(cache, tmp_path, monkeypatch):
    import cartpole
    bad = tmp_path / "bad-cc"
    bad.write_text("#!/bin/sh\nif [ \"$1\" = --version ]; then echo 'badcc 1.0'; exit 0; fi\n"
                   "echo 'badcc: internal compiler error: exploded' >&2\nexit 3\n")
    bad.chmod(0o755)
    monkeypatch.setenv("CC", str(bad))
    import ltvmpc.solvers.riccati_lib as riccati_lib
    monkeypatch.setattr(riccati_lib, "LIBRARIES", {})  # (no library of this size loaded in this process yet)
    with pytest.raises(ConfigurationError, match="exploded"):
        LTVMPC(cartpole.CartPole(), horizon=10, solver="riccati")


def test_no_control_step_compiles_anything(cache, tmp_path, monkeypatch):
    """Built at construction; the steps then run with a compiler that would fail."""
    import cartpole
    import ltvmpc.solvers.riccati_lib as riccati_lib
    monkeypatch.setattr(riccati_lib, "LIBRARIES", {})
    ctrl = LTVMPC(cartpole.CartPole(), horizon=10, solver="riccati")
    bad = tmp_path / "bad-cc"
    bad.write_text("#!/bin/sh\nexit 3\n")
    bad.chmod(0o755)
    monkeypatch.setenv("CC", str(bad))
    calls = []
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: calls.append(a) or pytest.fail("compiled in a step"))
    for _ in range(3):
        plan = ctrl.step(np.array([0.0, 0.0, 0.2, 0.0]))
        assert plan.fallback == ""
    assert calls == []


@pytest.mark.parametrize("key,value,valid", [("t_min", 0.0, "(0, 1e+12]"), ("tol", -1e-9, "(0, 1]"),
                                             ("max_iter", 2.5, "[1, 10000]"), ("refine", -1, "[0, 20]"),
                                             ("mu0", float("inf"), "[0, 1e+12]")])
def test_riccati_options_are_checked_by_name_and_range(key, value, valid):
    from ltvmpc.solvers import get_backend
    with pytest.raises(ConfigurationError, match=key) as e:
        get_backend("riccati", **{key: value})
    assert valid in str(e.value) and repr(value) in str(e.value)


def test_an_infeasible_hard_qp_ends_with_an_infeasibility_status_in_few_iterations():
    import cartpole
    from conftest import step_qp
    from ltvmpc.solvers import get_backend
    model = cartpole.CartPole()
    model.x_lb[1], model.x_ub[1] = -0.5, 0.5  # |p_dot| <= 0.5 m/s, hard below
    ctrl = LTVMPC(model, horizon=10, solver="riccati", soft_state_bounds=[True, False, True, True])
    qp = step_qp(ctrl, np.array([0.0, 3.0, 0.0, 0.0]), ctrl.disturbance_stack(None))  # at 3 m/s: |F| <= 10 N cannot brake to 0.5 in 0.02 s
    sol = get_backend("riccati").solve(qp)
    assert sol.status.startswith("primal_infeasible")
    # before the divergence test: all three starts ran to their limit of 50 iterations (150)
    assert sol.iterations <= 40, sol.iterations
    assert not get_backend("clarabel").solve(qp).ok  # (it is infeasible: Clarabel agrees)


def test_the_library_built_at_install_gives_the_specialised_solvers_closed_loop(monkeypatch):
    """Without a C compiler riccati runs on the generic library that pip install compiled (any stage sizes);
    its closed loop is the specialised library's."""
    from ltvmpc.uam import run_uam, uam_controller, uam_scenario
    fast = run_uam(uam_controller(2, solver="riccati"), uam_scenario(2, duration=1.0))
    import ltvmpc.native
    monkeypatch.setattr(ltvmpc.native, "c_compiler", lambda: None)
    ctrl = uam_controller(2, solver="riccati")
    assert ctrl.backend.library == "installed"
    generic = run_uam(ctrl, uam_scenario(2, duration=1.0))
    assert not any(generic.fallback)
    np.testing.assert_allclose(generic.u, fast.u, atol=1e-8)


@pytest.fixture
def riccati_build_flags(monkeypatch):
    """The compiler flags of every riccati library built during the test (an empty library cache first, so
    that each controller's library goes through load_library: built, or loaded from the disk cache)."""
    import ltvmpc.native as native
    from ltvmpc.solvers import riccati_lib
    if c_compiler() is None:
        pytest.skip("needs a C compiler")
    seen = []
    real = native.load_library
    monkeypatch.setattr(native, "load_library", lambda c, stem, flags, what: (seen.append(flags),
                                                                               real(c, stem, flags, what))[1])
    monkeypatch.setattr(riccati_lib, "LIBRARIES", {})
    return seen


def test_the_specialised_solver_is_built_with_flags_that_round_alike_on_every_cpu(riccati_build_flags):
    """The riccati library for a controller's stage sizes is compiled for the architecture, not the host CPU:
    no -march=native (the host's fused multiply-add and vector width changed which interior-point steps
    converged between an AMD and an Intel machine), and no contraction of a * b + c into one rounding."""
    from ltvmpc.solvers import riccati_lib
    seen = riccati_build_flags
    riccati_lib.library(3, 2, specialize=True)
    assert seen == [("-O3", "-ffp-contract=off", "-DNX=3", "-DNU=2")]
    assert not any("native" in f or f.startswith(("-mavx", "-mfma", "-mtune")) for f in seen[0])


def test_specialize_native_is_an_opt_in_build_for_the_host_cpu_with_the_same_plans(riccati_build_flags):
    """solver_options={"specialize": "native"} builds the library with the host CPU's flags (faster; its
    rounding may then differ between CPUs): the plans agree with the portable build's to far below the
    solver's tolerance, and the default stays portable."""
    import cartpole
    import ltvmpc.native as native
    seen = riccati_build_flags
    tuned = cartpole.make_controller(get_backend("riccati", specialize="native"))
    portable = cartpole.make_controller(get_backend("riccati"))
    assert tuned.backend.library == "specialised (host CPU)" and portable.backend.library == "specialised"
    assert native.host_flags()[0] in seen[0] and seen[1] == ("-O3", *native.arch_flags(), *seen[1][2:])
    x = np.array([0.0, 0.0, 0.3, 0.0])
    for _ in range(20):
        a, b = tuned.step(x), portable.step(x)
        assert a.ok and b.ok
        np.testing.assert_allclose(a.u, b.u, atol=1e-7)
        x = np.asarray(a.X[1])
    with pytest.raises(ConfigurationError, match="specialize must be None, True, False or 'native'"):
        get_backend("riccati", specialize="fast")
