"""learners.run and Agent.observe refuse a learner built for another env (trial length, Ts, basis)."""

from __future__ import annotations

import numpy as np
import pytest

from learners.comparison import check_agent_matches_env, run
from learners.iv import IVFeedforward
from ratff_gym.basis import FreeSignal, Polynomial
from ratff_gym.env import FlexibleStageEnv


@pytest.fixture(scope="module")
def wafer():
    return FlexibleStageEnv(basis=Polynomial())


@pytest.fixture(scope="module")
def bolder():
    return FlexibleStageEnv(stage="bolder", basis=Polynomial())


def test_a_learner_for_another_stage_is_refused(wafer, bolder):
    agent = IVFeedforward.for_env(wafer)
    with pytest.raises(ValueError, match="Ts"):
        run(bolder, agent, 1)
    assert len(run(wafer, agent, 2)) == 2  # its own env is fine


def test_a_learner_with_other_powers_is_refused(wafer):
    other = FlexibleStageEnv(basis=Polynomial(powers=(0, 1, 2, 3, 4)))
    agent = IVFeedforward.for_env(other)
    with pytest.raises(ValueError, match="basis"):
        run(wafer, agent, 1)


def test_a_learner_with_another_tau_or_size_is_refused(wafer):
    agent = IVFeedforward(Polynomial(tau=1.0), wafer.controller, wafer.Ts)
    with pytest.raises(ValueError, match="basis"):
        check_agent_matches_env(agent, wafer)
    agent = IVFeedforward(Polynomial(powers=(1, 2)), wafer.controller, wafer.Ts)
    with pytest.raises(ValueError, match="parameters"):
        check_agent_matches_env(agent, wafer)


@pytest.mark.parametrize("trials", [2.5, "3", None, 0, -1, True, np.nan])
def test_trials_must_be_a_positive_integer(wafer, trials):
    agent = IVFeedforward.for_env(wafer)
    with pytest.raises(ValueError, match="trials"):
        run(wafer, agent, trials)


def test_numpy_integer_trials_are_accepted(wafer):
    assert len(run(wafer, IVFeedforward.for_env(wafer), np.int64(1))) == 1


def test_observe_refuses_an_observation_of_another_length(wafer):
    agent = IVFeedforward.for_env(wafer)
    obs, _ = wafer.reset(seed=0)
    obs, reward, term, trunc, info = wafer.step(agent.act(obs))
    agent.observe(obs, reward, term, trunc, info)
    assert agent.n_samples == wafer.N
    short = {k: v[:100] for k, v in obs.items()}
    with pytest.raises(ValueError, match=f"N = {wafer.N}"):
        agent.observe(short, reward, term, trunc, {**info, "cost": float(np.sum(short["e"] ** 2))})
    agent.reset()  # the trial length is part of what the learner was built for: kept across reset
    with pytest.raises(ValueError, match="samples"):
        agent.observe(short, reward, term, trunc, info)


def _basis_ilc(env):
    from learners_common import wrong_wafer_model

    import learners
    return learners.BasisILC.for_env(env, model=wrong_wafer_model())


def _lifted_ilc(env):
    from learners_common import wrong_wafer_model

    import learners
    return learners.LiftedILC.for_env(env, model=wrong_wafer_model())


@pytest.mark.parametrize("make", [_basis_ilc, _lifted_ilc], ids=["BasisILC", "LiftedILC"])
def test_an_ilc_for_the_wafer_stage_is_refused_on_the_bolder_env(make):
    """The issue's case: BasisILC built for the wafer env and run on the Bolder env ended at 1.0e4x
    feedback-only. Refused by run (Ts, or the free signal's length), and, once the learner has seen a
    trial of its env, by observe (trial length)."""
    basis = FreeSignal if make is _lifted_ilc else Polynomial
    wafer, bolder = FlexibleStageEnv(basis=basis()), FlexibleStageEnv(stage="bolder", basis=basis())
    agent = make(wafer)
    with pytest.raises(ValueError, match="Ts = |parameters"):
        run(bolder, agent, 1)
    run(wafer, agent, 1)
    obs, _ = bolder.reset(seed=0)
    obs, reward, term, trunc, info = bolder.step(np.zeros(bolder.action_space.shape))
    with pytest.raises(ValueError, match=f"N = {wafer.N}"):
        agent.observe(obs, reward, term, trunc, info)


def test_a_cmaes_with_another_number_of_parameters_is_refused(wafer):
    from learners import BlackBoxAgent

    agent = BlackBoxAgent.for_env(FlexibleStageEnv(basis=Polynomial(powers=(1, 2, 3))))
    with pytest.raises(ValueError, match="parameters"):
        run(wafer, agent, 1)


def test_a_learner_for_another_controller_is_refused(wafer):
    """The non-collocated stage shares the wafer stage's Ts, N and basis but not its controller: an IV
    learner filters its data with the controller it was built for, so it must not run there."""
    noncollocated = FlexibleStageEnv(stage="noncollocated", basis=Polynomial())
    assert noncollocated.Ts == wafer.Ts and noncollocated.N == wafer.N
    with pytest.raises(ValueError, match="controller"):
        run(noncollocated, IVFeedforward.for_env(wafer), 1)
    rebuilt = IVFeedforward(Polynomial(), noncollocated.controller, noncollocated.Ts)  # the same controller
    assert len(run(noncollocated, rebuilt, 1)) == 1
    for make in (_basis_ilc, _lifted_ilc):  # a model-based learner forms SP_hat with its controller
        basis = FreeSignal if make is _lifted_ilc else Polynomial
        with pytest.raises(ValueError, match="controller"):
            run(FlexibleStageEnv(stage="noncollocated", basis=basis()), make(FlexibleStageEnv(basis=basis())), 1)


def test_for_env_fixes_the_trial_length_before_the_first_observation(wafer):
    agent = IVFeedforward.for_env(wafer)
    assert agent.n_samples == wafer.N
    obs = {"r": np.zeros(wafer.N + 1), "e": np.zeros(wafer.N + 1), "y": np.zeros(wafer.N + 1)}
    with pytest.raises(ValueError, match="samples"):
        agent.observe(obs, 0.0, True, False, {"theta": np.zeros(agent.n_params)})
