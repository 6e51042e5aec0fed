"""Feedforward learners for ratff_gym, all behind one interface (``Learner``: act / observe / reset /
predict), and the comparison loop.

- ``IVFeedforward``: instrumental-variable iterative feedforward (data only; Blanken Procedure 2).
- ``BasisILC``, ``ExtendedFIR``, ``LiftedILC``: model-based norm-optimal ILC (Bolder et al.).
- ``BlackBoxAgent`` (CMA-ES, optuna) and ``RLAgent`` (a trained stable-baselines3 model), with
  ``wrap_for_sb3`` (the wrappers SB3 needs) and ``learners.rl_train`` (``ratff train-rl``).
- ``run``: the comparison loop; ``oracle``: the best theta of the env's basis (evaluation only).
"""

from .agent import Agent, Learner, Safeguard, check_observation
from .blackbox import BlackBoxAgent
from .comparison import run
from .ilc import BasisILC, ExtendedFIR, LiftedILC
from .iv import IVFeedforward
from .oracle import oracle
from .rl import RLAgent, wrap_for_sb3

__all__ = ["Agent", "BasisILC", "BlackBoxAgent", "ExtendedFIR", "IVFeedforward", "Learner", "LiftedILC", "RLAgent",
           "Safeguard", "check_observation", "oracle", "run", "wrap_for_sb3"]
