"""Shared set-up of the learners' test suite: env factories, models and cached runs.

Imported explicitly by the ``test_learners_*`` modules (it is not a conftest). Runs are cached for the
whole session with ``functools.cache`` so that several tests assert on the records of one run; callers
must treat the returned records as read-only.
"""

from __future__ import annotations

import functools
import types

import control as ct
import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from ratff_gym import conditions, plants
from ratff_gym.loop import close_loop

WAFER_ID = ratff_gym.ENV_ID
BOLDER_ID = "ratff_gym/BolderMotion-v0"
NONCOLLOCATED_ID = "ratff_gym/NoncollocatedStage-v0"
TS = plants.WAFER_TS
#: Measurement noise of the "realistic" runs (m).
NOISE = conditions.NOISE_STD
#: Seed of every cached run.
SEED = 1
#: The two bases of the wafer-stage tests: the default polynomial xi^1..xi^5 and the default rational basis.
BASES = conditions.BASES


def wafer_env(basis: str = "polynomial", noise_std: float = NOISE, **kwargs) -> gym.Env:
    """The default wafer stage with the named basis."""
    return gym.make(WAFER_ID, basis=BASES[basis](), noise_std=noise_std, **kwargs)


def wrong_wafer_model() -> ct.StateSpace:
    """The wafer stage with 10 % errors in mass, stiffness and damping (the ILC's model)."""
    return conditions.wrong_model()


def costs(records) -> np.ndarray:
    """The trial costs of a run (m^2)."""
    return np.array([r["cost"] for r in records])


def normalized(records) -> np.ndarray:
    """The feedback-normalised trial costs of a run."""
    return np.array([r["normalized_cost"] for r in records])


@functools.cache
def feedback_cost() -> float:
    """Noise-free feedback-only cost of the default wafer task (m^2)."""
    return float(wafer_env("polynomial", 0.0).unwrapped.feedback_cost)


@functools.cache
def oracle_result(basis: str) -> tuple[np.ndarray, float]:
    """(theta, cost) of ``learners.oracle`` on the default wafer task (noise-free; the rational one takes
    several seconds, so it is computed once per session)."""
    theta, cost = learners.oracle(wafer_env(basis, 0.0))
    return np.asarray(theta).copy(), float(cost)


@functools.cache
def iv_records(basis: str, optimal: bool = False, noise_std: float = NOISE, trials: int = 6) -> list[dict]:
    """Records of ``IVFeedforward.for_env`` on the default wafer task."""
    env = wafer_env(basis, noise_std)
    return learners.run(env, learners.IVFeedforward.for_env(env, optimal=optimal), trials, seed=SEED)


@functools.cache
def ilc_records(basis: str, trials: int = 12) -> list[dict]:
    """Records of ``BasisILC.for_env`` with the 10 %-wrong model on the default wafer task."""
    env = wafer_env(basis)
    return learners.run(env, learners.BasisILC.for_env(env, model=wrong_wafer_model()), trials, seed=SEED)


# ---------------------------------------------------------------------- a plant whose inverse is in the basis
#: Mass (kg), damping (N s/m) and zero time constant (s) of the exactly invertible plants.
EXACT_M, EXACT_D, EXACT_B = 10.0, 50.0, 1e-3


def exact_plant(b: float = 0.0) -> ct.StateSpace:
    """The discrete plant P = (1 + b xi) / (m xi^2 + d xi), xi = (z - 1)/(z Ts), at Ts.

    Multiplying by z^2 Ts^2: P(z) = z Ts ((Ts + b) z - b) / ((z - 1)((m + d Ts) z - m)), which is proper
    (biproper: it has a direct feedthrough), has a rigid-body pole at z = 1, a stable pole at
    m / (m + d Ts) and, for b > 0, a stable zero at b / (b + Ts). Its inverse is exactly
    C_ff = (d xi + m xi^2) / (1 + b xi): theta* = [d, m] in Polynomial([1, 2]) (b = 0) or
    [d, m, b] in Rational([1, 2], [1])."""
    m, d = EXACT_M, EXACT_D
    num = np.polymul([TS, 0.0], [TS + b, -b])
    den = np.polymul([1.0, -1.0], [m + d * TS, -m])
    return ct.ss(ct.tf(num, den, TS))


def exact_controller() -> ct.StateSpace:
    """A stabilising controller for ``exact_plant``: the PID + lead + low-pass designed on the mass at 10 Hz."""
    return plants.pid_lead_lowpass(10.0, EXACT_M, TS)


def exact_env(basis, b: float = 0.0) -> gym.Env:
    """A noise-free env on ``exact_plant(b)`` (its loop is checked to be stable first)."""
    plant, controller = exact_plant(b), exact_controller()
    loop = close_loop(plant, controller, TS)
    assert np.max(np.abs(loop.closed_loop_poles)) < 1.0
    return gym.make(WAFER_ID, plant=plant, controller=controller, basis=basis, noise_std=0.0)


# ---------------------------------------------------------------------- the true plant is private
class Poison:
    """Stands in for the env's private simulator: any attribute access fails the test."""

    def __init__(self, what: str):
        object.__setattr__(self, "_what", what)

    def __getattr__(self, name):
        raise AssertionError(f"the learner read {object.__getattribute__(self, '_what')}.{name}")

    def __setattr__(self, name, value):
        raise AssertionError(f"the learner wrote {object.__getattribute__(self, '_what')}.{name}")


def private_objects(env) -> dict[int, str]:
    """id -> name of every env object that carries the true plant."""
    u = env.unwrapped
    runner, loop, task = u._runner, u._runner.loop, u._task
    objs = {"env": u, "wrapper": env, "runner": runner, "loop": loop, "loop.plant": loop.plant, "loop.S": loop.S,
            "loop.SP": loop.SP, "task": task, "task.Sr": task.Sr, "loop.closed_loop_poles": loop.closed_loop_poles}
    if task.SP_Psi_r is not None:
        objs["task.SP_Psi_r"] = task.SP_Psi_r
    return {id(v): k for k, v in objs.items()}


def reachable_private(agent, env) -> list[str]:
    """Names of the env's private objects reachable from the agent's attributes (depth-first walk through
    attributes, containers and closures; modules, classes and function globals are not followed)."""
    private = private_objects(env)
    found, seen, stack = [], set(), [agent]
    while stack:
        obj = stack.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if id(obj) in private:
            found.append(private[id(obj)])
            continue
        if isinstance(obj, np.ndarray | str | bytes | int | float | complex | type(None) | type | types.ModuleType):
            continue
        if isinstance(obj, dict):
            stack.extend(obj.keys())
            stack.extend(obj.values())
        elif isinstance(obj, list | tuple | set | frozenset):
            stack.extend(obj)
        elif isinstance(obj, types.FunctionType):
            stack.extend(cell.cell_contents for cell in obj.__closure__ or ())
        elif isinstance(obj, types.MethodType):
            stack.extend([obj.__self__, obj.__func__])
        elif hasattr(obj, "__dict__"):
            stack.extend(vars(obj).values())
    return found


def manual_run(env, agent, trials: int, seed: int) -> list[np.ndarray]:
    """learners.run by hand, with the env's simulator replaced by Poison during act() and observe()."""
    u = env.unwrapped
    agent.reset()
    thetas = []
    for k in range(trials):
        obs, _ = env.reset(seed=seed if k == 0 else None)
        saved = u._runner, u._task
        u._runner, u._task = Poison("env._runner"), Poison("env._task")
        try:
            theta = np.asarray(agent.act(obs), dtype=float)
        finally:
            u._runner, u._task = saved
        obs, reward, terminated, truncated, info = env.step(theta)
        u._runner, u._task = Poison("env._runner"), Poison("env._task")
        try:
            agent.observe(obs, reward, terminated, truncated, info)
        finally:
            u._runner, u._task = saved
        thetas.append(theta)
    return thetas


class Recorder:
    """Wraps an object and records the names of the attributes read through it."""

    def __init__(self, target):
        object.__setattr__(self, "_target", target)
        object.__setattr__(self, "read", [])

    def __getattr__(self, name):
        object.__getattribute__(self, "read").append(name)
        return getattr(object.__getattribute__(self, "_target"), name)


def attributes_read_by(factory, env) -> set[str]:
    """Names of the env attributes that ``factory(env)`` (e.g. ``IVFeedforward.for_env``) reads from
    ``env.unwrapped``."""
    recorder = Recorder(env.unwrapped)
    factory(types.SimpleNamespace(unwrapped=recorder))
    return set(recorder.read)
