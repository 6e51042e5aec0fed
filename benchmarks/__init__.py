"""Benchmarks of ratff_gym: O(N) trials and learner updates against control.forced_response, the lifted
N x N formulation of the papers, and sequential env steps.

Run ``python -m benchmarks`` (full: N = 10^3, 4 10^3, 10^4, 10^5) or ``python -m benchmarks --quick``;
results go to ``results/benchmarks/`` (``--out``). Modules: ``suite`` (the cases and the run),
``lifted`` (the lifted reference implementation), ``problems`` (references, envs, learners, the
python-control loop), ``measure`` (timing, tracemalloc), ``report`` (tables, targets,
files), ``machine`` (machine info).
"""

from .suite import FULL, QUICK, Config, run

__all__ = ["FULL", "QUICK", "Config", "run"]
