"""Feedforward learners for ratff_gym, all behind one agent interface, and the comparison loop.

- ``IVFeedforward``: instrumental-variable iterative feedforward (data only; Blanken Procedure 2).
- ``BasisILC``, ``ExtendedFIR``, ``LiftedILC``: model-based norm-optimal ILC (Bolder et al.).
- ``run``: the comparison loop; ``oracle``: the best theta of the env's basis (evaluation only).
"""

from .agent import Agent, check_observation
from .comparison import run
from .ilc import BasisILC, ExtendedFIR, LiftedILC
from .iv import IVFeedforward
from .oracle import oracle

__all__ = ["Agent", "BasisILC", "ExtendedFIR", "IVFeedforward", "LiftedILC", "check_observation", "oracle", "run"]
