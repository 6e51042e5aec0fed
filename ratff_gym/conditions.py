"""The standard conditions shared by the experiments, benchmarks and tests, each defined once.

The default env id is ``ratff_gym.ENV_ID`` (with the other registered ids in ``ratff_gym.ENV_IDS``);
here are the measurement noise of the "realistic" runs, the two bases every comparison reports, and the
model errors the model-based learners are given, named by their size.
"""

from __future__ import annotations

import control as ct

from . import plants
from .basis import Polynomial, Rational

#: Measurement noise (m, standard deviation of white noise on y) of the realistic runs.
NOISE_STD = 1e-8

#: The two bases of the comparisons, by name: the default polynomial xi^1..xi^5 and the default rational one.
BASES = {"polynomial": Polynomial, "rational": Rational}

#: A model 10 % wrong in mass, stiffness and damping (factors on the true values): what the model-based
#: learners get in the experiments and tests.
MODEL_ERROR_10_PERCENT = {"mass": 1.1, "stiffness": 0.9, "damping": 1.1}

#: A model 5 % wrong in mass and stiffness (the benchmarks' ILC learner).
MODEL_ERROR_5_PERCENT = {"mass": 1.05, "stiffness": 0.95}


def wrong_model(stage: plants.TwoMass = plants.WAFER, errors: dict[str, float] = MODEL_ERROR_10_PERCENT
                ) -> ct.StateSpace:
    """The plant model of ``stage`` with the given relative errors (continuous state space, N to m).

    Parameters
    ----------
    stage : ratff_gym.plants.TwoMass
        The true stage (default: the wafer stage).
    errors : dict
        Factors on its ``mass``, ``stiffness`` and ``damping`` (default: ``MODEL_ERROR_10_PERCENT``).

    Returns
    -------
    control.StateSpace
        The wrong model, as ``stage.perturbed(**errors).plant()``.
    """
    return stage.perturbed(**errors).plant()


__all__ = ["BASES", "MODEL_ERROR_10_PERCENT", "MODEL_ERROR_5_PERCENT", "NOISE_STD", "wrong_model"]
