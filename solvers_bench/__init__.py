"""solvers_bench - closed-loop solver benchmark suite for ltvmpc.

Run ``python -m solvers_bench --help``. Two commands:

* ``python -m solvers_bench [run] --out DIR`` - the closed-loop suite (scenarios x solvers x tolerance
  profiles, NMPC reference), ``results.csv``, ``report.md`` and plots;
* ``python -m solvers_bench speed --json FILE`` - step and solve times of every backend on the same states,
  the NMPC reference, and the scaling in the horizon.

It uses only ltvmpc's public API.
"""

__all__ = ["speed"]
