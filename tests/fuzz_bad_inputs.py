"""Enumerated bad inputs to the env, the vector env, their reset options and actions, and the learners.

Every input is tried with a 30 s alarm and sorted into: a clear error (a ``ValueError`` whose message
names the argument; a ``TypeError`` naming it where Gymnasium's vector envs raise one), a vague error
(a ``ValueError`` that does not), accepted and usable (the env runs a finite, non-diverged trial at
theta = 0; a refused step or reset leaves the env usable), accepted but not usable, a crash (any other
exception) and a hang. Some inputs of the constructor group are valid values of other arguments' types
(None, True, a small list); their acceptance is expected and listed with ``-v``.

Run: ``PYTHONPATH=. python3 tests/fuzz_bad_inputs.py [-v]``.
"""

from __future__ import annotations

import re
import signal as sg
import sys
import warnings
from collections.abc import Callable

import control as ct
import gymnasium as gym
import numpy as np

import learners
import ratff_gym
from learners.blackbox import BlackBoxAgent
from ratff_gym import plants
from ratff_gym.basis import FreeSignal, Polynomial, Rational
from ratff_gym.env import FlexibleStageEnv as Env
from ratff_gym.tasks import TASKS

BAD_SCALARS = [None, "1e-8", "x", [1, 2], np.ones(3), 1j, float("nan"), float("inf"), -1.0, -1e-300, 1e300,
               True, {}, object()]
#: Words a clear message of each case name holds (default: the name itself).
WORDS = {"powers-entry": "powers", "reference-scale": "reference", "power": "powers", "rational-power": "powers",
         "scaled-loop": "unstable|units", "Ts-scale": "Ts", "weight-zero-on-move": "weight", "weight-huge": "weight",
         "ref-complex": "reference", "ref-short": "reference", "ref-2d": "reference", "ref-constant": "reference",
         "plant-unstable-loop": "unstable", "plant-mimo": "plant|SISO|input", "plant-improper": "improper",
         "tau": "tau", "denominator": "denominator|powers"}

#: (group, name, words a clear message holds, a callable that uses the input: True when the result is usable)
Case = tuple[str, str, str, Callable[[], bool]]


def _trial_is_usable(env) -> bool:
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(env.action_space.shape))
    return bool(not info["diverged"] and np.isfinite(reward) and np.isfinite(env.feedback_cost))


def _built(make) -> Callable[[], bool]:
    """Build the env (a basis object goes into an env) and run a trial at theta = 0."""
    def use() -> bool:
        obj = make()
        env = obj if isinstance(obj, Env) else Env(basis=obj) if isinstance(obj, Rational | FreeSignal) else None
        return True if env is None else _trial_is_usable(env)
    return use


def constructor_cases() -> list[Case]:
    P, C, Ts = plants.wafer_stage()
    r = TASKS["wafer"].reference(TASKS["wafer"].first, Ts)
    Cc = ct.tf([1e6, 1e7], [1, 100])
    out: list[tuple[str, object]] = []
    for v in BAD_SCALARS:
        out += [("noise_std", lambda v=v: Env(noise_std=v)), ("Ts", lambda v=v: Env(plant=P, controller=Cc, Ts=v)),
                ("stable_inversion", lambda v=v: Env(stable_inversion=v)), ("stage", lambda v=v: Env(stage=v)),
                ("weight", lambda v=v: Env(weight=v)), ("action_bounds", lambda v=v: Env(action_bounds=v)),
                ("reference", lambda v=v: Env(reference=v)), ("render_mode", lambda v=v: Env(render_mode=v)),
                ("tau", lambda v=v: Rational(tau=v)), ("basis", lambda v=v: Env(basis=v)),
                ("plant", lambda v=v: Env(plant=v, controller=C)), ("powers", lambda v=v: Polynomial(powers=v)),
                ("powers-entry", lambda v=v: Polynomial(powers=(1, v))),
                ("denominator", lambda v=v: Rational(denominator=(v,))),
                ("disturbance", lambda v=v: Env(disturbance=v))]
    for s in (1e30, 1e100, 1e200, 1e300, -1e31):
        out.append(("reference-scale", lambda s=s: Env(reference=s * r)))
    for p in (41, 60, 400, 10**9, 30, 25):
        out.append(("power", lambda p=p: Env(basis=Polynomial(powers=(2, p)))))
        out.append(("rational-power", lambda p=p: Env(basis=Rational(numerator=(2, p), denominator=(1,)))))
    for sp, sc in ((1e300, 1), (1e300, 1e-300), (1e-300, 1e300), (1e-300, 1), (1, 1e300), (1, 1e-300), (1e150, 1e-150)):
        out.append(("scaled-loop", lambda sp=sp, sc=sc: Env(plant=sp * P, controller=sc * C)))
    for ts in (1e300, 1e3, 1.0, 1e-12, 1e-300):
        out.append(("Ts-scale", lambda ts=ts: Env(plant=P, controller=Cc, Ts=ts)))
    out += [("weight-zero-on-move", lambda: Env(weight=np.where(np.arange(r.size) < 300, 1.0, 0.0))),
            ("weight-huge", lambda: Env(weight=1e300)), ("ref-complex", lambda: Env(reference=r + 1j)),
            ("ref-short", lambda: Env(reference=[0.0])), ("ref-2d", lambda: Env(reference=np.ones((2, 3)))),
            ("ref-constant", lambda: Env(reference=np.zeros(100))),
            ("plant-unstable-loop", lambda: Env(plant=ct.tf([1], [1, -1, 0]), controller=C)),
            ("plant-mimo", lambda: Env(plant=ct.rss(2, 2, 2), controller=C)),
            ("plant-improper", lambda: Env(plant=ct.tf([1, 0, 0, 0], [1, 0, 0]), controller=C))]
    return [("constructor", name, WORDS.get(name, re.escape(name)), _built(make)) for name, make in out]


BAD_ACTIONS = {"complex": np.zeros(7) + 1j, "strings": ["a"] * 7, "short": np.zeros(3), "long": np.zeros(8),
               "2d": np.zeros((1, 7)), "nan": np.full(7, np.nan), "inf": np.full(7, np.inf), "none": None,
               "object": np.array([object()] * 7), "scalar": 0.0, "dict": {"theta": np.zeros(7)}}


def _step_then_usable(env, action) -> bool:
    """Step with a bad action: refused (ValueError propagates) or a finite trial; the env must then run a
    normal trial."""
    env.reset(seed=0)
    _, reward, _, _, info = env.step(action)
    finite = bool(np.isfinite(reward) and np.all(np.isfinite(info["f"])))
    return finite and _trial_is_usable(env)


def action_and_reset_cases() -> list[Case]:
    env = Env()
    r = env.reference
    out: list[Case] = [("action", f"theta-{k}", "theta|action|shape|real|numeric|finite",
                        lambda a=a: _step_then_usable(env, a)) for k, a in BAD_ACTIONS.items()]
    out.append(("action", "theta-1e300", "theta", lambda: _step_then_usable(env, np.full(7, 1e300))))
    bad_refs = {"complex": r + 1j, "huge": 1e40 * r, "short": r[:10], "str": "x", "2d": np.ones((2, r.size)),
                "nan": np.full(r.size, np.nan), "none-list": [None] * r.size}

    def reset_then_usable(options) -> bool:
        try:
            env.reset(options=options)
        finally:
            usable = _trial_is_usable(env)
        return usable

    out += [("reset", f"reference-{k}", "reference", lambda v=v: reset_then_usable({"reference": v}))
            for k, v in bad_refs.items()]
    out += [("reset", "unknown-option", "unknown reset options", lambda: reset_then_usable({"refrence": r})),
            ("reset", "plant_seed-not-random", "plant_seed", lambda: reset_then_usable({"plant_seed": 3})),
            ("reset", "options-list", "options", lambda: reset_then_usable(["reference"]))]
    random_env = Env(stage="random", plant_seed=1)
    for k, v in {"negative": -1, "str": "x", "float": 2.5, "bool": True, "none": None}.items():
        def use(v=v) -> bool:
            try:
                random_env.reset(options={"plant_seed": v})
            finally:
                usable = _trial_is_usable(random_env)
            return usable
        out.append(("reset", f"plant_seed-{k}", "plant_seed", use))
    return out


def vector_cases() -> list[Case]:
    def make(**kwargs):
        return gym.make_vec(ratff_gym.ENV_ID, vectorization_mode="vector_entry_point", **kwargs)

    out: list[Case] = []
    for v in (0, -1, 2.5, "3", True, None):
        out.append(("vector", f"num_envs-{v!r}", "num_envs", lambda v=v: make(num_envs=v) is None))
    venv = make(num_envs=3)

    def step_then_usable(actions) -> bool:
        venv.reset(seed=0)
        try:
            _, reward, *_ = venv.step(actions)
        finally:
            usable = bool(np.all(venv.step(np.zeros((3, 7)))[1] > -1.0 - 1e-9))
        return usable and bool(np.all(np.isfinite(reward)))

    def reset_then_usable(**kwargs) -> bool:
        try:
            venv.reset(**kwargs)
        finally:
            venv.reset(seed=0)
            usable = bool(np.all(np.isfinite(venv.step(np.zeros((3, 7)))[1])))
        return usable

    bad_actions = {"rows": np.zeros((2, 7)), "params": np.zeros((3, 6)), "1d": np.zeros(7), "3d": np.zeros((3, 7, 1)),
                   "nan": np.where(np.eye(3, 7) > 0, np.nan, 0.0), "complex": np.zeros((3, 7)) + 1j,
                   "strings": [["a"] * 7] * 3}
    out += [("vector", f"actions-{k}", "actions|shape|real|row", lambda a=a: step_then_usable(a))
            for k, a in bad_actions.items()]
    masks = {"list": [True, False, True], "short": np.array([True]), "int": np.array([1, 0, 1]),
             "none": np.zeros(3, dtype=bool)}
    out += [("vector", f"reset_mask-{k}", "reset_mask", lambda m=m: reset_then_usable(options={"reset_mask": m}))
            for k, m in masks.items()]
    out += [("vector", "seed-list-length", "seed", lambda: reset_then_usable(seed=[1, 2])),
            ("vector", "reference-shape", "reference",
             lambda: reset_then_usable(options={"reference": np.ones((2, 5))})),
            ("vector", "options-list", "options", lambda: reset_then_usable(options=["reset_mask"])),
            ("vector", "unknown-option", "unknown reset options", lambda: reset_then_usable(options={"foo": 1})),
            ("vector", "render_mode", "render", lambda: make(num_envs=2, render_mode="rgb_array") is None)]
    return out


def learner_cases() -> list[Case]:
    poly = Env(basis=Polynomial())
    bolder = Env(stage="bolder", basis=Polynomial())
    model = plants.wafer_stage_plant(m1=plants.WAFER.m1 * 1.1)
    out: list[Case] = []
    for kwargs in ({"max_iter": 0}, {"max_iter": -3}, {"max_iter": 2.5}, {"tol": float("nan")}, {"tol": 0.0},
                   {"tol": float("inf")}, {"reject_factor": 0.5}, {"reject_factor": float("nan")}):
        key = next(iter(kwargs))
        out.append(("learner", f"IV-{key}={kwargs[key]!r}", key,
                    lambda k=kwargs: learners.IVFeedforward.for_env(poly, **k) is None))
    for kwargs in ({"wf": -1.0}, {"wf": float("nan")}, {"wf": "0"}, {"wdf": -1e-3}, {"wdf": float("inf")},
                   {"weight": 0.0}, {"weight": -1.0}, {"weight": float("nan")}):
        key = next(iter(kwargs))
        out.append(("learner", f"BasisILC-{key}={kwargs[key]!r}", key,
                    lambda k=kwargs: learners.BasisILC.for_env(poly, model=model, **k) is None))
    for trials in (2.5, "3", None, 0, -1, True, float("nan")):
        out.append(("learner", f"run-trials={trials!r}", "trials",
                    lambda t=trials: learners.run(poly, learners.IVFeedforward.for_env(poly), t) is None))
    out += [("learner", "IV-wafer-on-bolder", "Ts",
             lambda: learners.run(bolder, learners.IVFeedforward.for_env(poly), 1) is None),
            ("learner", "IV-other-powers", "basis",
             lambda: learners.run(poly, learners.IVFeedforward.for_env(Env(basis=Polynomial(powers=(0, 1, 2, 3, 4)))),
                                  1) is None),
            ("learner", "BasisILC-wafer-on-bolder", "Ts",
             lambda: learners.run(bolder, learners.BasisILC.for_env(poly, model=model), 1) is None)]
    env = Env()

    def cmaes_observe(theta_of) -> bool:
        agent = BlackBoxAgent.for_env(env, seed=0)
        obs, _ = env.reset(seed=0)
        nxt, reward, term, trunc, info = env.step(agent.act(obs))
        agent.observe(nxt, reward, term, trunc, {**info, "theta": theta_of(info["theta"])})
        return False  # a wrong theta accepted is never usable

    out += [("learner", "CMA-ES-observe-short-theta", "theta|entries", lambda: cmaes_observe(lambda t: t[:5])),
            ("learner", "CMA-ES-observe-nan-theta", "theta|NaN", lambda: cmaes_observe(lambda t: np.r_[t[:6], np.nan]))]
    return out


def all_cases() -> list[Case]:
    return constructor_cases() + action_and_reset_cases() + vector_cases() + learner_cases()


OUTCOMES = ("clear ValueError", "clear TypeError", "vague ValueError", "accepted (usable)", "accepted (not usable)",
            "crash", "hang")
#: Outcomes that are what a bad input should get (a TypeError only where Gymnasium's own vector envs raise one,
#: for a reset mask that is not a bool array).
GOOD = ("clear ValueError", "clear TypeError", "accepted (usable)")


def main(verbose: bool = False) -> dict[str, dict[str, int]]:
    """Try every case; print and return {group: {outcome: count}} (and the lines of what is not a clear
    error or a usable acceptance)."""
    warnings.simplefilter("ignore")

    def alarm(*_):
        raise TimeoutError

    sg.signal(sg.SIGALRM, alarm)
    cases = all_cases()
    table: dict[str, dict[str, int]] = {}
    for group, name, words, use in cases:
        counts = table.setdefault(group, dict.fromkeys(OUTCOMES, 0))
        sg.alarm(30)
        try:
            outcome = "accepted (usable)" if use() else "accepted (not usable)"
            detail = ""
        except ValueError as exc:
            clear = re.search(words, str(exc), flags=re.IGNORECASE) is not None
            outcome, detail = ("clear ValueError" if clear else "vague ValueError"), str(exc)[:140]
        except TypeError as exc:
            clear = name.startswith("reset_mask") and re.search(words, str(exc)) is not None
            outcome, detail = ("clear TypeError" if clear else "crash"), f"TypeError: {str(exc)[:120]}"
        except TimeoutError:
            outcome, detail = "hang", "more than 30 s"
        except Exception as exc:  # noqa: BLE001 - counting what is not a ValueError is the point
            outcome, detail = "crash", f"{type(exc).__name__}: {str(exc)[:120]}"
        finally:
            sg.alarm(0)
        counts[outcome] += 1
        if outcome not in GOOD or (verbose and outcome != "clear ValueError"):
            print(f"{outcome}: {group} {name}: {detail}")
    total = dict.fromkeys(OUTCOMES, 0)
    for group, counts in table.items():
        print(f"{group}: {sum(counts.values())} inputs: {counts}")
        for k, v in counts.items():
            total[k] += v
    print(f"all: {len(cases)} inputs: {total}")
    return table


if __name__ == "__main__":
    main(verbose="-v" in sys.argv[1:])
