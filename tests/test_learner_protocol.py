"""The learner protocol (``learners.Learner``) and the safeguard the iterative learners share."""

from __future__ import annotations

import numpy as np
import pytest

import learners
from learners.agent import Learner, Safeguard, trial_cost


@pytest.mark.parametrize("cls", [learners.IVFeedforward, learners.BasisILC, learners.ExtendedFIR, learners.LiftedILC,
                                 learners.BlackBoxAgent, learners.RLAgent])
def test_every_learner_follows_the_protocol_and_shares_one_predict(cls):
    assert issubclass(cls, Learner)
    assert cls.predict is Learner.predict


def test_a_learner_must_act_observe_and_reset():
    class Incomplete(Learner):
        def act(self, obs):
            return np.zeros(1)

    with pytest.raises(TypeError, match="abstract"):
        Incomplete()


def test_safeguard_keeps_the_best_trial_and_rejects_a_trial_far_above_it():
    guard = Safeguard(reject_factor=2.0)
    assert guard.best_theta is None
    assert not guard.rejects(4.0, np.array([1.0]))
    assert not guard.rejects(3.0, np.array([2.0]))  # cheaper: the new best
    np.testing.assert_array_equal(guard.best_theta, [2.0])
    assert not guard.rejects(6.0, np.array([3.0]))  # 2x the best: still accepted, not the best
    assert guard.rejects(6.1, np.array([4.0]))
    np.testing.assert_array_equal(guard.best_theta, [2.0])
    guard.new_task()
    assert guard.best_theta is None and not guard.rejects(100.0, np.array([5.0]))


def test_safeguard_never_compares_with_a_diverged_best():
    guard = Safeguard()
    assert not guard.rejects(float("inf"), np.array([1.0]))
    assert not guard.rejects(1e30, np.array([2.0]))
    np.testing.assert_array_equal(guard.best_theta, [2.0])


def test_trial_cost_is_the_reported_cost_or_the_error_energy():
    e = np.array([1.0, 2.0])
    assert trial_cost(e, {"cost": 0.5}) == 0.5
    assert trial_cost(e, {}) == 5.0
