"""The deterministic learners compared head to head, each with the basis it learns in."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym

import learners
from ratff_gym.basis import FreeSignal, Polynomial, Rational
from ratff_gym.conditions import wrong_model

#: Model errors of the model-based learners: mass, stiffness and damping factors (Bolder et al. V).


@dataclass(frozen=True)
class LearnerSpec:
    """A learner of the comparison: its name, the basis its env uses and how to build it for an env."""

    name: str
    basis: Callable[[], object]
    make: Callable[[gym.Env], learners.Agent]
    kind: str  # "polynomial", "rational" or "lifted": which oracle it is compared with


def deterministic_lineup(model=None) -> list[LearnerSpec]:
    """Lifted ILC, polynomial/rational ILC, extended FIR, and IV with and without ``optimal``.

    Parameters
    ----------
    model : control.StateSpace, optional
        The plant model (N to m) of the model-based learners (default: ``ratff_gym.conditions.wrong_model()``,
        the wafer stage 10 % off in mass, stiffness and damping).

    Returns
    -------
    list of LearnerSpec
        The eight learners, each with its basis and the oracle kind it is compared with.
    """
    model = wrong_model() if model is None else model
    return [
        LearnerSpec("lifted ILC", FreeSignal, lambda env: learners.LiftedILC.for_env(env, model=model), "lifted"),
        LearnerSpec("ILC polynomial", Polynomial, lambda env: learners.BasisILC.for_env(env, model=model),
                    "polynomial"),
        LearnerSpec("extended FIR", Rational, lambda env: learners.ExtendedFIR.for_env(env, model=model), "rational"),
        LearnerSpec("ILC rational", Rational, lambda env: learners.BasisILC.for_env(env, model=model), "rational"),
        LearnerSpec("IV polynomial", Polynomial, lambda env: learners.IVFeedforward.for_env(env), "polynomial"),
        LearnerSpec("IV rational", Rational, lambda env: learners.IVFeedforward.for_env(env), "rational"),
        LearnerSpec("IV-optimal polynomial", Polynomial,
                    lambda env: learners.IVFeedforward.for_env(env, optimal=True), "polynomial"),
        LearnerSpec("IV-optimal rational", Rational,
                    lambda env: learners.IVFeedforward.for_env(env, optimal=True), "rational"),
    ]
