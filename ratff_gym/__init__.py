"""ratff-gym: iterative (rational) feedforward tuning of flexible motion stages as a Gymnasium env.

``import ratff_gym`` registers ``ratff_gym/FlexibleStage-v0`` (``ENV_ID``, the wafer stage) and the Bolder
and non-collocated variants (all in ``ENV_IDS``). Modules: ``plants`` (stages as python-control objects),
``references`` (fourth-order moves), ``basis`` (polynomial and rational feedforward), ``inversion``
(stable inversion), ``loop`` (O(N) closed-loop simulation), ``env`` and ``vector_env``; ``iterative_env``
registers ``ratff_gym/IterativeTuning-v0`` (one episode = one task of K trials). ``evaluation`` is the
door to the true plant, for oracles and evaluation only; ``conditions`` holds the noise level, bases and
model errors the experiments share; ``files`` writes files atomically.
"""

from gymnasium.envs.registration import register, registry

from .basis import FreeSignal, Polynomial, Rational
from .env import FlexibleStageEnv
from .inversion import NoncausalFilter, UnitCircleRootError
from .iterative_env import IterativeTuningEnv
from .loop import UnstableLoopError

__version__ = "0.1.0"

#: The default env: the wafer stage (``FlexibleStageEnv()``).
ENV_ID = "ratff_gym/FlexibleStage-v0"
#: Registered ids and their keyword arguments.
ENV_IDS = {
    ENV_ID: {},
    "ratff_gym/BolderMotion-v0": {"stage": "bolder"},
    "ratff_gym/NoncollocatedStage-v0": {"stage": "noncollocated"},
}

for _id, _kwargs in ENV_IDS.items():
    if _id not in registry:
        register(id=_id, entry_point="ratff_gym.env:FlexibleStageEnv",
                 vector_entry_point="ratff_gym.vector_env:FlexibleStageVectorEnv", kwargs=_kwargs)

#: Registered ids of the iterative-tuning env (one episode = one task of K trials; ``gym.make_vec`` gives a
#: ``SyncVectorEnv`` of them) and their keyword arguments.
ITERATIVE_ENV_ID = "ratff_gym/IterativeTuning-v0"
ITERATIVE_ENV_IDS = {ITERATIVE_ENV_ID: {}}

for _id, _kwargs in ITERATIVE_ENV_IDS.items():
    if _id not in registry:
        register(id=_id, entry_point="ratff_gym.iterative_env:IterativeTuningEnv", kwargs=_kwargs)

__all__ = ["ENV_ID", "ENV_IDS", "ITERATIVE_ENV_ID", "ITERATIVE_ENV_IDS", "FlexibleStageEnv", "FreeSignal",
           "IterativeTuningEnv", "NoncausalFilter", "Polynomial", "Rational", "UnitCircleRootError",
           "UnstableLoopError"]
