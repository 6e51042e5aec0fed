"""The benchmark's test problems: references of any length, envs, learners part-way through learning,
and the python-control closed loop of the default stage."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import cached_property

import control as ct
import numpy as np

from learners import BasisILC, IVFeedforward
from ratff_gym import FlexibleStageEnv, Polynomial, Rational, plants
from ratff_gym.conditions import MODEL_ERROR_5_PERCENT, NOISE_STD, wrong_model
from ratff_gym.references import Move, default_move, fourth_order_reference

#: A shorter, gentler move for trials below 2000 samples (about 340 samples of motion at 2.5 kHz).
SHORT_MOVE = Move(0.05, 0.5, 20.0, 5e3, 2e6)


def reference_of_length(N: int, Ts: float = plants.WAFER_TS) -> np.ndarray:
    """A fourth-order move padded with its final value to N samples: the default wafer move after 500
    samples at rest for N >= 2000, else a shorter move after min(200, N/5) samples.

    Parameters
    ----------
    N : int
        Trial length (samples).
    Ts : float
        Sample time (s).

    Returns
    -------
    numpy.ndarray
        Reference position (m), shape (N,).

    Raises
    ------
    ValueError
        If the move does not fit in N samples.
    """
    if N >= 2000:
        x = fourth_order_reference(default_move(), Ts, pre=500)
    else:
        x = fourth_order_reference(SHORT_MOVE, Ts, pre=min(200, N // 5))
    if x.size > N:
        raise ValueError(f"N = {N} is too short for the benchmark move ({x.size} samples)")
    return np.concatenate([x, np.full(N - x.size, x[-1])])


def basis_of(kind: str) -> Rational:
    """'rational' (the env default: numerator {1,2,4,5}, denominator {1,2,3}) or 'polynomial' (xi^1..5).

    Parameters
    ----------
    kind : str
        "rational" or "polynomial".

    Returns
    -------
    Rational
        A new basis (``Polynomial`` for "polynomial"), not yet bound to a sample time.

    Raises
    ------
    ValueError
        For any other ``kind``.
    """
    if kind == "rational":
        return Rational()
    if kind == "polynomial":
        return Polynomial()
    raise ValueError(f"basis must be 'rational' or 'polynomial', got {kind!r}")


@dataclass
class Snapshot:
    """A learner that has learned from one feedback-only trial, and the trial it is about to learn from
    (run at the theta it proposed): one update is ``copy.deepcopy(learner).observe(*trial)``."""

    learner: IVFeedforward | BasisILC
    obs: dict
    reward: float
    info: dict

    @property
    def trial(self) -> tuple:
        return self.obs, self.reward, True, False, self.info

    def fresh(self) -> IVFeedforward | BasisILC:
        return copy.deepcopy(self.learner)


def make_env(r: np.ndarray, kind: str, noise_std: float = NOISE_STD) -> FlexibleStageEnv:
    """The flexible-stage env on reference ``r`` with the basis ``kind``.

    Parameters
    ----------
    r : numpy.ndarray
        Reference (m), shape (N,).
    kind : str
        "rational" or "polynomial" (see :func:`basis_of`).
    noise_std : float
        Standard deviation of the measurement noise (m).

    Returns
    -------
    FlexibleStageEnv
    """
    return FlexibleStageEnv(reference=r, basis=basis_of(kind), noise_std=noise_std)


def learn_one_update(env: FlexibleStageEnv, learner, seed: int = 0) -> Snapshot:
    """Trial 0 (feedback only), its update, and trial 1 at the theta it gave.

    Parameters
    ----------
    env : FlexibleStageEnv
        The env (reset here).
    learner : IVFeedforward or BasisILC
        A fresh learner for ``env``; it learns from trial 0 in place.
    seed : int
        Seed of ``env.reset``.

    Returns
    -------
    Snapshot
        The learner and trial 1.
    """
    obs, _ = env.reset(seed=seed)
    obs, reward, _, _, info = env.step(learner.act(obs))
    learner.observe(obs, reward, True, False, info)
    obs, reward, _, _, info = env.step(learner.act(obs))
    return Snapshot(learner, obs, reward, info)


class Problem:
    """Everything the cases need at one trial length N (built lazily, reused across cases)."""

    def __init__(self, N: int, seed: int = 0):
        self.N = int(N)
        self.seed = int(seed)
        self.r = reference_of_length(self.N)
        self.Ts = plants.WAFER_TS
        self._envs: dict[str, FlexibleStageEnv] = {}

    def env(self, kind: str) -> FlexibleStageEnv:
        """The env of basis ``kind`` on this problem's reference (made once, then reused).

        Parameters
        ----------
        kind : str
            "rational" or "polynomial".

        Returns
        -------
        FlexibleStageEnv
        """
        if kind not in self._envs:
            self._envs[kind] = make_env(self.r, kind)
        return self._envs[kind]

    @cached_property
    def iv(self) -> dict[str, Snapshot]:
        """IV learners (polynomial and rational) one update into learning."""
        out = {}
        for kind in ("polynomial", "rational"):
            env = make_env(self.r, kind)
            out[kind] = learn_one_update(env, IVFeedforward.for_env(env), self.seed)
        return out

    @cached_property
    def ilc(self) -> Snapshot:
        """A rational ILC learner (plant model 5 % wrong: ``MODEL_ERROR_5_PERCENT``) one update into learning."""
        env = make_env(self.r, "rational")
        model = wrong_model(plants.WAFER, MODEL_ERROR_5_PERCENT)
        return learn_one_update(env, BasisILC.for_env(env, model), self.seed)

    def theta(self, kind: str) -> np.ndarray:
        """A good theta of the basis on this task: the IV learner's after one update.

        Parameters
        ----------
        kind : str
            "rational" or "polynomial".

        Returns
        -------
        numpy.ndarray
            A copy, shape (n_params,).
        """
        return self.iv[kind].learner.theta.copy()

    def thetas(self, kind: str, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` distinct thetas near ``theta(kind)`` (relative spread 1e-3): trials of an RL or
        Monte Carlo run, none of which hits a cache of an earlier one.

        Parameters
        ----------
        kind : str
            "rational" or "polynomial".
        count : int
            How many.
        rng : numpy.random.Generator
            Source of the spread.

        Returns
        -------
        numpy.ndarray
            Shape (count, n_params).
        """
        base = self.theta(kind)
        return base * (1.0 + 1e-3 * rng.standard_normal((count, base.size)))

    @cached_property
    def closed_loop(self) -> ct.StateSpace:
        """The discrete closed loop from (r, f) to e as one python-control system: the ZOH-sampled true
        plant, the env's controller and two summing junctions."""
        return closed_loop_system(self.env("rational"))


def closed_loop_system(env: FlexibleStageEnv) -> ct.StateSpace:
    """(r, f) -> e of the default wafer stage in python-control (``control.interconnect``).

    Parameters
    ----------
    env : FlexibleStageEnv
        An env on the default wafer stage (its controller and sample time are used).

    Returns
    -------
    control.StateSpace
        Discrete (sample time Ts): inputs r (m) and f (N), output e (m).

    Raises
    ------
    ValueError
        If the env's stage is not the default wafer stage.
    """
    u = env.unwrapped
    if u.stage != "wafer":
        raise ValueError("the python-control reference loop is built for the default wafer stage")
    Pd = ct.sample_system(plants.wafer_stage()[0], u.Ts, "zoh")
    Cd = u.controller
    P = ct.ss(Pd.A, Pd.B, Pd.C, Pd.D, u.Ts, inputs="u", outputs="y", name="P")
    C = ct.ss(Cd.A, Cd.B, Cd.C, Cd.D, u.Ts, inputs="e", outputs="u_fb", name="C")
    error = ct.summing_junction(["r", "-y"], "e", name="error", dt=u.Ts)
    force = ct.summing_junction(["u_fb", "f"], "u", name="force", dt=u.Ts)
    return ct.interconnect([P, C, error, force], inputs=["r", "f"], outputs=["e"], name="closed_loop")


def forced_response_error(sys: ct.StateSpace, r: np.ndarray, f: np.ndarray, Ts: float) -> np.ndarray:
    """e from ``control.forced_response`` of the closed loop on the same samples.

    Parameters
    ----------
    sys : control.StateSpace
        The loop of :func:`closed_loop_system`.
    r : numpy.ndarray
        Reference (m), shape (N,).
    f : numpy.ndarray
        Feedforward force (N), shape (N,).
    Ts : float
        Sample time (s).

    Returns
    -------
    numpy.ndarray
        The error e (m), shape (N,).
    """
    t = np.arange(r.size) * Ts
    return np.asarray(ct.forced_response(sys, T=t, U=np.vstack([r, f])).outputs, dtype=float).ravel()
