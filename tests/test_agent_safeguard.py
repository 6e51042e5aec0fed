"""The trial-level safeguard of ``learners.Agent`` on a real env: a trial that costs more than
``reject_factor`` times the BEST trial of the task so far (not the last one) sends the agent back to
the best theta with its gain halved."""

from __future__ import annotations

import numpy as np
import pytest
from learners_common import wafer_env

import learners

#: Trial costs of the script, as multiples of the feedback-only cost: trial 2 is worse than trial 1 but
#: within 2x of it (accepted), trial 3 is within 2x of trial 2 but not of the best (trial 1).
SCRIPTED_COSTS = (1.0, 0.5, 0.9, 1.5)
REJECT_FACTOR = 2.0


class ScriptedAgent(learners.Agent):
    """An agent whose update ignores the data and proposes the next theta of a fixed script (the last
    one again once the script is used up). Only the base class's safeguard decides what is applied."""

    name = "scripted"

    def __init__(self, script: list[np.ndarray], **kwargs):
        self.script = [np.asarray(t, dtype=float) for t in script]
        super().__init__(self.script[0].size, theta0=self.script[0], **kwargs)

    def _on_reset(self) -> None:
        self.position = 0

    def _update(self, r, e, y, theta, info):
        self.position = min(self.position + 1, len(self.script) - 1)
        return self.script[self.position].copy(), {"status": f"script step {self.position}"}


def _thetas_with_costs(env, ratios) -> list[np.ndarray]:
    """Thetas on the line s * theta_opt whose noise-free trial cost is ``ratio`` x the feedback-only cost.

    With the polynomial basis e is affine in theta, so the cost along the line is a quadratic in s, fitted
    exactly from three trials (s = -1, 0, 1); ratios below 1 are met on the side towards theta_opt
    (0 < s < 1), ratios above 1 on the other side (s < 0). The ratio 1 itself is theta = 0."""
    theta_opt, _ = learners.oracle(env)

    def cost(s):
        env.reset()
        return float(env.step(s * theta_opt)[4]["cost"])

    c0, c_plus, c_minus = cost(0.0), cost(1.0), cost(-1.0)
    a, b = 0.5 * (c_plus + c_minus) - c0, 0.5 * (c_plus - c_minus)
    thetas = []
    for ratio in ratios:
        roots = np.real(np.roots([a, b, c0 * (1.0 - ratio)]))
        (s,) = roots[roots < 0] if ratio > 1 else roots[(roots >= 0) & (roots < 1)]
        thetas.append(s * theta_opt)
    return thetas


@pytest.fixture(scope="module")
def scripted_run():
    env = wafer_env("polynomial", noise_std=0.0)
    script = [np.zeros(env.unwrapped.basis.n_params)]  # feedback only: cost 1.0 x the feedback cost
    script += _thetas_with_costs(env, SCRIPTED_COSTS[1:])
    agent = ScriptedAgent(script, gain=1.0, reject_factor=REJECT_FACTOR)
    records = learners.run(env, agent, len(SCRIPTED_COSTS) + 1, seed=0)
    return env, script, agent, records


def test_the_script_produces_the_intended_costs(scripted_run):
    """Precondition of the test below: the env really ran the four scripted trials at these costs."""
    env, script, _, records = scripted_run
    feedback = env.unwrapped.feedback_cost
    got = [r["cost"] / feedback for r in records[: len(SCRIPTED_COSTS)]]
    np.testing.assert_allclose(got, SCRIPTED_COSTS, rtol=1e-8)
    for record, theta in zip(records, script, strict=False):
        np.testing.assert_allclose(record["theta"], theta, rtol=1e-14)


def test_a_trial_worse_than_twice_the_best_goes_back_to_the_best_theta(scripted_run):
    """1.0, 0.5, 0.9 are accepted; 1.5 is within 2x of the last accepted trial (0.9) but not of the best
    (0.5): it is rejected, and the next trial applies the 0.5 trial's theta with the gain halved."""
    env, script, agent, records = scripted_run
    assert [r["rejected"] for r in records[: len(SCRIPTED_COSTS)]] == [False, False, False, True]
    assert records[3]["gain"] == 0.5
    np.testing.assert_array_equal(records[4]["theta"], script[1])
    assert records[4]["cost"] == pytest.approx(0.5 * env.unwrapped.feedback_cost, rel=1e-8)
    assert not records[4]["rejected"]
    # the gain stays halved: the update after the rejection moves half-way to the script's next theta
    np.testing.assert_allclose(agent.theta, script[1] + 0.5 * (script[-1] - script[1]), rtol=1e-12)
