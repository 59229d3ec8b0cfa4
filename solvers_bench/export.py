"""Export the QPs the benchmark solved as a test set that qpbenchmark can load.

Each QP is saved with ``qpsolvers.Problem.save`` (``.npz`` of dense arrays, the only form its ``load``
reads back; the terminal ellipse as its inscribed 16-gon, since qpsolvers problems have no cones). :func:`write_test_set` adds ``ltvmpc_uam.py``, a qpbenchmark
``TestSet`` that yields them (and a plain iterator when qpbenchmark is not installed).
"""

from __future__ import annotations

from pathlib import Path

TEST_SET = '''"""ltvmpc UAM-on-a-pipe LTV-MPC QPs, exported by solvers_bench (one .npz per QP, qpsolvers.Problem.save)."""

from pathlib import Path

import qpsolvers

HERE = Path(__file__).resolve().parent


def problems():
    """Yield ``(name, qpsolvers.Problem)`` for every exported QP, sorted by name."""
    for f in sorted(HERE.glob("*.npz")):
        yield f.stem, qpsolvers.Problem.load(str(f))


try:
    from qpbenchmark.problem import Problem as _BenchProblem
    from qpbenchmark.test_set import TestSet as _TestSet

    class LtvmpcUam(_TestSet):
        """qpbenchmark test set of ltvmpc's sparse LTV-MPC QPs."""

        @property
        def description(self) -> str:
            return "Sparse LTV-MPC QPs of a wheeled aerial manipulator balancing on a pipe (ltvmpc)."

        @property
        def title(self) -> str:
            return "ltvmpc UAM"

        @property
        def sparse_only(self) -> bool:
            return True

        def __iter__(self):
            import scipy.sparse as sp
            for name, p in problems():
                csc = lambda m: None if m is None else sp.csc_matrix(m)
                yield _BenchProblem(csc(p.P), p.q, csc(p.G), p.h, csc(p.A), p.b, p.lb, p.ub, name=name)
except ImportError:  # qpbenchmark not installed: problems() still works
    pass
'''


def save_qps(qps, folder: Path, stem: str) -> list[Path]:
    """Save ``qps`` (ConicQP) as ``folder/<stem>_<k>.npz``."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    import qpsolvers
    for k, qp in enumerate(qps):
        p = folder / f"{stem}_{k:03d}.npz"
        sp_prob = qp.to_qpsolvers(16)
        # qpsolvers' save/load round-trips dense arrays only (sparse ones are pickled, load refuses pickles)
        dense = [m.toarray() if hasattr(m, "toarray") else m for m in
                 (sp_prob.P, sp_prob.q, sp_prob.G, sp_prob.h, sp_prob.A, sp_prob.b, sp_prob.lb, sp_prob.ub)]
        qpsolvers.Problem(*dense).save(str(p))
        out.append(p)
    return out


def write_test_set(folder: Path) -> Path:
    """Write the qpbenchmark ``TestSet`` module next to the saved QPs."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "ltvmpc_uam.py"
    path.write_text(TEST_SET)
    return path
