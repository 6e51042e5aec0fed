"""The targets of issue 12 (trials, batches and updates near the machine's limit), measured in one run.

Ratios against "today's code" compare this tree with another version of the project (``--reference
PATH``: a worktree of an older commit, e.g. ``git worktree add /tmp/ratff-ref e69e9ad``). Both are timed
in fresh processes by ``benchmarks/limits_worker.py``, alternately (ours, reference, ours, ...),
``rounds`` times (``trial_rounds`` for the trial case); medians are taken per side over every timed
call, and the note of a trial row gives the spread of the per-round ratios. Both sides time the same
thing: ``env.step`` of ``FlexibleStageEnv`` with a fresh theta per call, after the same untimed warm-up
calls. Without a reference tree the issue's own figures (measured on e69e9ad) are quoted beside the new
ones and the ratio is against them.

Cases: one rational trial (fresh theta, noise on) at N = 1e4 and 1e5; a noise-free trial against
``control.forced_response`` like for like (same theta, same samples); the vector env at batch 256 against
sequential steps (N = 2433 and 1e5) and its peak memory (tracemalloc) in (batch, N) float64 arrays;
trials at N = 1e5 under load; ``import ratff_gym`` beyond its dependencies; the first trial of a process
with a cold and a warm JIT cache.

Under load, wall time is shared: on C cores, k busy processes beside the trial make k + 1 runnable
processes, and with k + 1 > C each gets at most C / (k + 1) of a core, so beside two busy processes on
two cores a trial (or anything else) takes at least 1.5x its idle wall time from fair sharing alone,
and other users of a shared machine add to that. The load test therefore measures (see
:meth:`Limits.under_load`): the one-process-per-core case (C - 1 busy processes: the cores are not
oversubscribed; goal 1.5x in wall time); beside two busy processes, the trial's wall slow-down divided
by that of a single-threaded control computation of the same CPU time run the same way (what any
CPU-bound process gets; goal 1.5x); the CPU-time slow-down beside two busy processes (the trial's own
cost; goal 1.5x); default BLAS threads against one; and the raw wall slow-down beside two busy
processes as measured.
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from ratff_gym import ENV_ID

from .problems import NOISE_STD, Problem, basis_of, closed_loop_system, forced_response_error, make_env

WORKER = Path(__file__).with_name("limits_worker.py")
HERE = Path(__file__).resolve().parents[1]
#: A busy background process: numpy products in a loop (what parallel sweep workers do).
BUSY = "import numpy as np\na = np.random.rand(400, 400)\nwhile True:\n    a @ a\n"
#: The busy processes run their BLAS on one thread each, like the workers of a sweep with one per core.
BUSY_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: Figures of issue 12, measured on e69e9ad (quoted when no reference tree is given).
ISSUE = {
    ("trial", 10_000): 1.1e-3, ("trial", 100_000): 6.3e-3,
    ("sequential", 2433): 177e-3, ("vector", 2433): 155e-3,
    ("loaded", "polynomial"): 20e-3 / 1.2e-3,
}

#: The cases of :class:`Limits` (``LimitsConfig.cases``, ``--limits-cases``): single trials, the vector env
#: (batch 256 and N = 1e5), forced_response like for like, peak memory, the load test, import and first trial.
LIMIT_CASES = ("trial", "vector", "forced_response", "memory", "load", "import")

COLUMNS = ["target", "case", "N", "batch", "ours", "reference", "ratio", "goal", "holds", "note"]


@dataclass(frozen=True)
class LimitsConfig:
    """What to run (``reference``: path of the tree to compare with, or None)."""

    trial_sizes: tuple[int, ...] = (10_000, 100_000)
    #: timed env.step calls per process for each trial size (distinct thetas) and rounds of the trial case
    trial_repeats: tuple[int, ...] = (60, 20)
    trial_rounds: int = 5
    vector_n: int = 2433
    big_n: int | None = 100_000
    batch: int = 256
    rounds: int = 3
    repeats: int = 9
    forced_sizes: tuple[int, ...] = (10_000, 100_000)
    load_test: bool = True
    #: timed trials (and control calls) per process in the load test
    load_repeats: int = 15
    cold_jit: bool = True
    reference: Path | None = None
    seed: int = 0
    #: the cases to run (names of ``LIMIT_CASES``; all by default)
    cases: tuple[str, ...] = LIMIT_CASES


FULL_LIMITS = LimitsConfig()
QUICK_LIMITS = LimitsConfig(trial_sizes=(2433,), trial_repeats=(4,), trial_rounds=1, big_n=None, batch=8, rounds=1,
                            repeats=2, forced_sizes=(2433,), load_test=False, cold_jit=False)


def _median(values) -> float:
    return float(np.median(np.asarray(values, dtype=float)))


def _cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells it, else the CPU count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def run_worker(tree: Path, tasks: list[dict], extra_env: dict | None = None) -> list[dict]:
    """Run the tasks in a fresh process with ``PYTHONPATH=tree``.

    Parameters
    ----------
    tree : pathlib.Path
        Root of the project tree to measure.
    tasks : list of dict
        Tasks of ``benchmarks/limits_worker.py`` (its module docstring lists them).
    extra_env : dict or None
        Environment variables added for the process (e.g. BLAS threads, ``NUMBA_CACHE_DIR``).

    Returns
    -------
    list of dict
        One result per task, as the worker printed it (times in s).

    Raises
    ------
    RuntimeError
        If the worker process fails (the end of its stderr is in the message).
    """
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", ""))
    if not env["OMP_NUM_THREADS"]:
        del env["OMP_NUM_THREADS"]
    env.update(extra_env or {})
    out = subprocess.run([sys.executable, str(WORKER)], input=json.dumps(tasks), capture_output=True, text=True,
                         env=env, cwd=tempfile.gettempdir(), check=False)
    if out.returncode != 0:
        raise RuntimeError(f"benchmark worker failed for {tree}:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


class BusyProcesses:
    """``count`` background processes doing BLAS products while the block runs (stopped by their pid)."""

    def __init__(self, count: int = 2):
        self.count = count
        self.procs: list[subprocess.Popen] = []

    def __enter__(self):
        env = dict(os.environ, **BUSY_ENV)
        self.procs = [subprocess.Popen([sys.executable, "-c", BUSY], stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL, env=env) for _ in range(self.count)]
        time.sleep(1.0)
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs = []


@dataclass
class _Timings:
    """What ``Limits.compare`` measured for a list of tasks under one condition, over several calls:
    wall times per task (ours, reference), CPU times per side and task, and the worker's extras per side."""

    ours: list
    ref: list
    cpu: tuple
    extras: tuple

    @classmethod
    def empty(cls, n: int) -> _Timings:
        return cls([[] for _ in range(n)], [[] for _ in range(n)], ([[] for _ in range(n)], [[] for _ in range(n)]),
                   ([{} for _ in range(n)], [{} for _ in range(n)]))

    def add(self, ours: list, ref: list, cpu: tuple, extras: tuple) -> None:
        for i in range(len(ours)):
            self.ours[i].extend(ours[i])
            self.ref[i].extend(ref[i])
            for side in (0, 1):
                self.cpu[side][i].extend(cpu[side][i])
                self.extras[side][i].update(extras[side][i])


def _row(**values) -> dict:
    row = dict.fromkeys(COLUMNS)
    row.update(values)
    return row


class Limits:
    """Runs the cases; ``rows`` collects one row per target."""

    def __init__(self, config: LimitsConfig, log=print):
        self.config = config
        self.rows: list[dict] = []
        self.log = log
        self.rng = np.random.default_rng(config.seed)
        self._problems: dict[int, Problem] = {}
        #: of the last ``compare``: CPU times per task (ours, reference) and what the workers reported
        self.cpu: tuple[list, list] = ([], [])
        self.extras: tuple[list, list] = ([], [])

    def problem(self, N: int) -> Problem:
        """The test problem at trial length N (built once, then reused).

        Parameters
        ----------
        N : int
            Trial length (samples).

        Returns
        -------
        Problem
        """
        if N not in self._problems:
            self._problems[N] = Problem(N, self.config.seed)
        return self._problems[N]

    def thetas(self, N: int, count: int, kind: str = "rational") -> list[list[float]]:
        """``count`` distinct thetas near the IV learner's after one update at N, as lists (for JSON).

        Parameters
        ----------
        N : int
            Trial length (samples).
        count : int
            How many.
        kind : str
            The basis, "rational" or "polynomial".

        Returns
        -------
        list of list of float
            ``count`` parameter vectors of n_params entries.
        """
        return self.problem(N).thetas(kind, count, self.rng).tolist()

    def compare(self, tasks: list[dict], extra_env: dict | None = None, busy: bool | int = False,
                rounds: int | None = None) -> tuple[list, list]:
        """Per task: (our times, reference times), alternating the two trees ``rounds`` times.

        Also sets ``cpu`` (process CPU times per task, s), ``extras`` (thread count, numba pool) per side and
        ``per_round`` (the median wall time of each round, per side and task).

        Parameters
        ----------
        tasks : list of dict
            Tasks of ``benchmarks/limits_worker.py``.
        extra_env : dict or None
            Environment variables added for the worker processes.
        busy : bool or int
            Run every worker beside that many busy BLAS processes (True: two).
        rounds : int or None
            Rounds per tree (default ``config.rounds``).

        Returns
        -------
        tuple of (list, list)
            Per task, the wall times (s) of every round: this tree's, then the reference tree's (empty lists
            without a reference tree).
        """
        ours = [[] for _ in tasks]
        ref = [[] for _ in tasks]
        self.cpu = ([[] for _ in tasks], [[] for _ in tasks])
        self.extras = ([{} for _ in tasks], [{} for _ in tasks])
        self.per_round = ([[] for _ in tasks], [[] for _ in tasks])
        trees = [(HERE, ours, 0)] + ([(self.config.reference, ref, 1)] if self.config.reference else [])
        count = 2 if busy is True else int(busy)
        for _ in range(self.config.rounds if rounds is None else rounds):
            for tree, sink, side in trees:
                if count:
                    with BusyProcesses(count):
                        results = run_worker(tree, tasks, extra_env)
                else:
                    results = run_worker(tree, tasks, extra_env)
                for i, res in enumerate(results):
                    times = res.get("times", [res.get("seconds")])
                    sink[i].extend(times)
                    self.per_round[side][i].append(_median(times))
                    self.cpu[side][i].extend(res.get("cpu_times", []))
                    self.extras[side][i].update({k: res[k] for k in ("threads", "numba_pool") if k in res})
        return ours, ref

    # ------------------------------------------------------------------ cases
    def run(self) -> list[dict]:
        cfg = self.config
        unknown = sorted(set(cfg.cases) - set(LIMIT_CASES))
        if unknown:
            raise ValueError(f"cases: unknown {unknown}; choose from {', '.join(LIMIT_CASES)}")
        if "trial" in cfg.cases or "vector" in cfg.cases:
            self.trials_and_vector()
        if "forced_response" in cfg.cases:
            self.forced_response()
        if cfg.big_n and "vector" in cfg.cases:
            self.big_vector(cfg.big_n)
        if "memory" in cfg.cases:
            self.peak_memory(cfg.big_n or cfg.vector_n)
        if cfg.load_test and "load" in cfg.cases:
            self.under_load()
        if "import" in cfg.cases:
            self.import_and_first_trial()
        return self.rows

    def _vs(self, target, case, N, ours, ref_times, issue_key, goal, batch=None, note=""):
        ours_s = _median(ours)
        if ref_times:
            ref_s, source = _median(ref_times), "reference tree"
        elif issue_key in ISSUE:
            ref_s, source = ISSUE[issue_key], "issue 12's figure"
        else:
            ref_s, source = None, ""
        ratio = None if ref_s is None else ref_s / ours_s
        holds = None if ratio is None or goal is None else ratio >= goal
        self.rows.append(_row(target=target, case=case, N=N, batch=batch, ours=ours_s, reference=ref_s, ratio=ratio,
                              goal=goal, holds=holds, note=(f"reference: {source}; " if source else "") + note))

    def trials_and_vector(self) -> None:
        cfg = self.config
        goals = {10_000: 4.0, 100_000: 2.5}
        repeats = dict(zip(cfg.trial_sizes, cfg.trial_repeats, strict=False))
        sizes = cfg.trial_sizes if "trial" in cfg.cases else ()
        tasks = [{"kind": "trial", "N": N, "basis": "rational", "noise": NOISE_STD,
                  "repeats": repeats.get(N, cfg.repeats), "thetas": self.thetas(N, repeats.get(N, cfg.repeats))}
                 for N in sizes]
        vector = "vector" in cfg.cases
        if vector:
            batch = self.thetas(cfg.vector_n, cfg.batch)
            tasks.append({"kind": "sequential", "N": cfg.vector_n, "noise": NOISE_STD, "repeats": 3, "thetas": batch})
            # a batched step is short (~15 ms): the median of 15 per process, so that a burst of load on the
            # shared machine during a few of them does not set it
            tasks.append({"kind": "vector", "N": cfg.vector_n, "noise": NOISE_STD, "repeats": 15, "thetas": batch})
        rounds = max(cfg.rounds, cfg.trial_rounds) if sizes else cfg.rounds
        self.log(f"limits: trials and vector env ({rounds} rounds per tree)")
        ours, ref = self.compare(tasks, rounds=rounds)
        cpu, per_round = self.cpu, self.per_round
        for i, N in enumerate(sizes):
            note = f"median env.step ({len(ours[i])} calls in {rounds} processes per tree, alternating)"
            if per_round[1][i]:
                ratios = [b / a for a, b in zip(per_round[0][i], per_round[1][i], strict=True)]
                note += f"; per round {min(ratios):.2f}-{max(ratios):.2f}x"
            if cpu[0][i] and cpu[1][i]:
                ours_cpu, ref_cpu = _median(cpu[0][i]), _median(cpu[1][i])
                note += f"; in process CPU time {ours_cpu * 1e6:.0f} us vs {ref_cpu * 1e6:.0f} us " \
                        f"({ref_cpu / ours_cpu:.2f}x)"
            self._vs("one rational trial, fresh theta, noise on: faster than today's code", "trial", N, ours[i],
                     ref[i], ("trial", N), goals.get(N), note=note)
        if not vector:
            return
        n = len(sizes)
        seq_ours, vec_ours = _median(ours[n]), _median(ours[n + 1])
        seq_ref = _median(ref[n]) if ref[n] else (ISSUE.get(("sequential", cfg.vector_n)) if cfg.batch == 256
                                                  else None)
        source = "reference tree" if ref[n] else "issue 12's figure"
        if seq_ref is not None:
            self.rows.append(_row(
                target="vector env: batched step vs today's sequential steps", case="vector env", N=cfg.vector_n,
                batch=cfg.batch, ours=vec_ours, reference=seq_ref, ratio=seq_ref / vec_ours, goal=10.0,
                holds=seq_ref / vec_ours >= 10.0,
                note=f"reference: {source} ({cfg.batch} sequential env.step); aim 30x"))
        self.rows.append(_row(
            target="vector env: batched step vs this code's sequential steps", case="vector env", N=cfg.vector_n,
            batch=cfg.batch, ours=vec_ours, reference=seq_ours, ratio=seq_ours / vec_ours, goal=None, holds=None,
            note=f"{cfg.batch} sequential env.step of this code"))
        if ref[n + 1]:
            self.rows.append(_row(
                target="vector env: batched step vs today's batched step", case="vector env", N=cfg.vector_n,
                batch=cfg.batch, ours=vec_ours, reference=_median(ref[n + 1]),
                ratio=_median(ref[n + 1]) / vec_ours, goal=None, holds=None, note="reference tree"))

    def forced_response(self) -> None:
        """Like for like: a noise-free env.step at a fixed theta against forced_response of the same loop.

        Both in this process, interleaved (a block of env.step calls, then one forced_response call, three
        times), with BLAS on one thread throughout: building the problem (the IV learner's theta) makes
        BLAS calls whose worker threads would otherwise spin beside the first timed calls."""
        from ratff_gym.kernels import single_threaded_blas

        for N in self.config.forced_sizes:
            self.log(f"limits: forced_response at N = {N}")
            with single_threaded_blas():
                p = self.problem(N)
                env = make_env(p.r, "rational", noise_std=0.0)
                env.reset(seed=0)
                theta = p.theta("rational")
                f = env.step(theta)[4]["f"]
                sys_ = closed_loop_system(env)
                for _ in range(3):  # warm up (first calls of the process)
                    env.step(theta)
                forced_response_error(sys_, p.r, f, p.Ts)
                ours, ref = [], []
                for _ in range(3):
                    for _ in range(self.config.repeats):  # cheap: many calls, so a preempted one does not count
                        gc.disable()
                        t = time.perf_counter()
                        env.step(theta)
                        ours.append(time.perf_counter() - t)
                        gc.enable()
                    t = time.perf_counter()
                    forced_response_error(sys_, p.r, f, p.Ts)
                    ref.append(time.perf_counter() - t)
            self._vs("trial like for like vs control.forced_response", "forced_response", N, ours, ref, None, 150.0)
            self.rows[-1]["note"] = "reference: control.forced_response; noise off, same theta, same samples; " \
                                    "interleaved in this process, BLAS on one thread"

    def big_vector(self, N: int) -> None:
        """Batched vs sequential at a long trial (never slower), in this process, three alternations of the
        256 sequential steps (their arrays dropped step by step), the 256 sequential steps with their data
        kept, and the batched one; appends two rows (wall-time medians; the spread of the per-alternation
        ratios and the CPU-time ratio in the first one's note). Sequential steps whose arrays are dropped
        reuse the same few MB from the cache; the batch writes (256, N) arrays to memory, as sequential
        steps whose data are kept must.

        Parameters
        ----------
        N : int
            Trial length (samples).
        """
        cfg = self.config
        self.log(f"limits: vector env vs sequential at N = {N}")
        thetas = np.asarray(self.thetas(N, cfg.batch))
        p = self.problem(N)
        env = make_env(p.r, "rational")
        env.reset(seed=0)
        venv = gym.make_vec(ENV_ID, num_envs=cfg.batch, vectorization_mode="vector_entry_point", reference=p.r,
                            basis=basis_of("rational"), noise_std=NOISE_STD)
        venv.reset(seed=0)
        venv.step(thetas)  # warm-up (the first step allocates the arrays the next ones reuse)
        env.step(thetas[0])
        seq, kept, vec, seq_cpu, vec_cpu = [], [], [], [], []
        for _ in range(3):  # alternating, so that a change of the machine's load hits both sides alike
            c, t = time.process_time(), time.perf_counter()
            for th in thetas:
                env.step(th)
            seq.append(time.perf_counter() - t)
            seq_cpu.append(time.process_time() - c)
            t = time.perf_counter()
            results = [env.step(th) for th in thetas]  # the 256 trials' data kept, as the batch returns them
            kept.append(time.perf_counter() - t)
            del results
            c, t = time.process_time(), time.perf_counter()
            venv.step(thetas)
            vec.append(time.perf_counter() - t)
            vec_cpu.append(time.process_time() - c)
        venv.close()
        ratios = [a / b for a, b in zip(seq, vec, strict=True)]
        self.rows.append(_row(
            target="vector env at a long trial: never slower than sequential", case="vector env", N=N, batch=cfg.batch,
            ours=_median(vec), reference=_median(seq), ratio=_median(seq) / _median(vec), goal=1.0,
            holds=_median(seq) / _median(vec) >= 1.0,
            note=f"reference: this code's sequential env.step, each step's arrays dropped before the next (they "
                 f"are reused from the cache, where the batch writes 3 x 205 MB); medians of 3 alternations, per "
                 f"alternation {min(ratios):.2f}-{max(ratios):.2f}x; in process CPU time {_median(vec_cpu):.3g} s "
                 f"vs {_median(seq_cpu):.3g} s ({_median(seq_cpu) / _median(vec_cpu):.2f}x)"))
        self.rows.append(_row(
            target="vector env at a long trial: never slower than sequential steps whose data are kept",
            case="vector env", N=N, batch=cfg.batch, ours=_median(vec), reference=_median(kept),
            ratio=_median(kept) / _median(vec), goal=1.0, holds=_median(kept) / _median(vec) >= 1.0,
            note="reference: this code's sequential env.step with the 256 trials' observations and infos kept "
                 "(what one batched step returns); medians of the same 3 alternations"))

    def peak_memory(self, N: int) -> None:
        """Peak memory (tracemalloc) of one vector-env step at batch ``config.batch``; appends one row.

        Measured while the caller still holds the previous step's arrays and again once it has released
        them; the goal is counted in (batch, N) float64 arrays.

        Parameters
        ----------
        N : int
            Trial length (samples).
        """
        cfg = self.config
        self.log(f"limits: peak memory of a vector step at batch {cfg.batch}, N = {N}")
        p = self.problem(N)
        thetas = np.asarray(self.thetas(N, cfg.batch))
        venv = gym.make_vec(ENV_ID, num_envs=cfg.batch, vectorization_mode="vector_entry_point", reference=p.r,
                            basis=basis_of("rational"), noise_std=NOISE_STD)
        venv.reset(seed=0)
        held = venv.step(thetas)  # the caller still holds these: the next step allocates new e, y, f
        peaks = []
        for release in (False, True):
            if release:  # the caller has dropped every earlier step: the env writes into the last arrays
                del held
                held = None
            gc.collect()
            tracemalloc.start()
            tracemalloc.reset_peak()
            out = venv.step(thetas)
            peaks.append(tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
            del out
        del held
        venv.close()
        array_bytes = cfg.batch * N * 8
        units = peaks[0] / array_bytes
        allowed = 3.0 + 16e6 / array_bytes
        self.rows.append(_row(
            target=f"peak memory of a vector step (in ({cfg.batch}, N) float64 arrays)", case="memory", N=N,
            batch=cfg.batch, ours=peaks[0] / 1e6, reference=None, ratio=units, goal=3.0, holds=units <= allowed,
            note=f"tracemalloc peak {peaks[0] / 1e6:.0f} MB while the caller holds the previous step's arrays "
                 f"(new e, y, f + block buffers), {peaks[1] / 1e6:.1f} MB once it has released them (reused); one "
                 f"({cfg.batch}, N) array is {array_bytes / 1e6:.0f} MB; goal: 3 arrays + at most 16 MB of buffers"))

    def under_load(self) -> None:
        """Trials at N = 1e5 idle, beside busy processes, and beside them with BLAS on one thread.

        Wall time beside busy processes measures how the OS shares the cores as much as the trial: on C
        cores, k busy processes and the trial are k + 1 runnable processes, so with k >= C each gets at
        most C / (k + 1) of a core (2/3 for two beside a trial on two cores: 1.5x wall from fair sharing
        alone), and other jobs on a shared machine take more. So the rows are:

        - **one process per core** (issue 12, point 3): beside C - 1 busy processes (C processes in all,
          as a sweep or vector env with one worker per core), the trial's wall time against idle, goal
          1.5x; the cores are not oversubscribed, so this is what the code itself adds under load;
        - **beside two busy processes, relative to a control**: the trial's wall slow-down divided by
          that of a single-threaded control computation of about the same length (the worker's
          "control": a recursive filter in scipy, no BLAS) timed in the same processes the same way,
          goal 1.5x: what the trial loses beyond what any CPU-bound process gets;
        - the CPU-time slow-down beside two busy processes (the trial's own cost, goal 1.5x);
        - the default BLAS threads against one BLAS thread (oversubscription would show here);
        - the raw wall-time slow-down beside two busy processes (the literal target; fair sharing alone
          makes it 1.5x on two cores, so it cannot be met there and is reported as measured).

        CPU / wall is the share of a core the trial got: above 1 it ran more than one thread
        (oversubscription), below 1 it waited for a core (starved)."""
        cfg = self.config
        N = cfg.big_n or max(cfg.trial_sizes)
        cores = _cores()
        beside = max(1, cores - 1)
        kinds = ("polynomial", "rational")
        tasks = [{"kind": "trial", "N": N, "basis": kind, "noise": NOISE_STD, "repeats": cfg.load_repeats,
                  "thetas": self.thetas(N, cfg.load_repeats, kind)} for kind in kinds]
        # one control per trial, of its CPU time (calibrated in the worker): time slicing treats a call
        # by its length
        tasks += [{"kind": "control", "N": N, "repeats": cfg.load_repeats, "match": i} for i in range(len(kinds))]
        ctl = len(kinds)
        self.log(f"limits: trials at N = {N} idle, beside {beside} and beside two busy BLAS processes "
                 f"({cores} cores)")
        # the conditions alternate within each round, so that other jobs on the machine weigh on all alike
        conditions = {"idle": (None, 0), "core": (None, beside), "busy": (None, 2), "one": (BUSY_ENV, 2)}
        got = {name: _Timings.empty(len(tasks)) for name in conditions}
        for _ in range(cfg.rounds):
            for name, (extra_env, busy) in conditions.items():
                got[name].add(*self.compare(tasks, extra_env=extra_env, busy=busy, rounds=1), self.cpu, self.extras)
        idle_ours, idle_ref, idle_cpu = got["idle"].ours, got["idle"].ref, got["idle"].cpu
        core_ours, core_ref = got["core"].ours, got["core"].ref
        busy_ours, busy_ref, busy_cpu, busy_extras = got["busy"].ours, got["busy"].ref, got["busy"].cpu, \
            got["busy"].extras
        one_ours, one_ref = got["one"].ours, got["one"].ref

        def share(cpu, wall):
            return _median(cpu) / _median(wall) if cpu and wall else float("nan")

        def slow(loaded, idle, i):
            return _median(loaded[i]) / _median(idle[i])

        for i, kind in enumerate(kinds):  # (a) one process per core
            ratio = slow(core_ours, idle_ours, i)
            note = f"ours {_median(idle_ours[i]) * 1e3:.2f} ms idle, {_median(core_ours[i]) * 1e3:.2f} ms beside " \
                   f"{beside} busy process(es) ({cores} cores: one process per core); a single-threaded control " \
                   f"of the same CPU time {slow(core_ours, idle_ours, ctl + i):.2f}x (trial / control " \
                   f"{ratio / slow(core_ours, idle_ours, ctl + i):.2f}x)"
            if idle_ref[i]:
                note += f"; reference tree {slow(core_ref, idle_ref, i):.2f}x"
            self.rows.append(_row(
                target=f"{kind} trial, one process per core (beside {beside} busy): wall-time slow-down (at most "
                       "1.5x)", case="under load", N=N, ours=_median(core_ours[i]), reference=_median(idle_ours[i]),
                ratio=ratio, goal=1.5, holds=ratio <= 1.5, note=note))
        for i, kind in enumerate(kinds):  # (b) beside two busy processes, relative to the control
            control_slow = slow(busy_ours, idle_ours, ctl + i)
            trial_slow = slow(busy_ours, idle_ours, i)
            ratio = trial_slow / control_slow
            note = f"trial {trial_slow:.2f}x ({_median(idle_ours[i]) * 1e3:.2f} -> " \
                   f"{_median(busy_ours[i]) * 1e3:.2f} ms), single-threaded control {control_slow:.2f}x " \
                   f"({_median(idle_ours[ctl + i]) * 1e3:.2f} -> {_median(busy_ours[ctl + i]) * 1e3:.2f} ms) in the " \
                   "same processes, of the trial's CPU time"
            if idle_ref[i]:
                note += f"; reference tree {slow(busy_ref, idle_ref, i) / slow(busy_ref, idle_ref, ctl + i):.2f}x"
            self.rows.append(_row(
                target=f"{kind} trial beside two busy processes: wall-time slow-down / a control's (at most 1.5x)",
                case="under load", N=N, ours=_median(busy_ours[i]), reference=_median(idle_ours[i]), ratio=ratio,
                goal=1.5, holds=ratio <= 1.5, note=note))
        for i, kind in enumerate(kinds):
            threads = _median(busy_ours[i]) / _median(one_ours[i])
            note = f"ours {_median(one_ours[i]) * 1e3:.2f} ms with BLAS on one thread, " \
                   f"{_median(busy_ours[i]) * 1e3:.2f} ms with the default BLAS threads " \
                   f"(CPU / wall {share(busy_cpu[0][i], busy_ours[i]):.2f})"
            if one_ref[i]:
                note += f"; reference tree {_median(busy_ref[i]) / _median(one_ref[i]):.2f}x " \
                        f"({_median(one_ref[i]) * 1e3:.2f} -> {_median(busy_ref[i]) * 1e3:.2f} ms, CPU / wall " \
                        f"{share(busy_cpu[1][i], busy_ref[i]):.2f})"
            self.rows.append(_row(
                target=f"{kind} trial beside two busy processes: default BLAS threads vs one thread (at most 1.5x)",
                case="BLAS threads", N=N, ours=_median(busy_ours[i]), reference=_median(one_ours[i]), ratio=threads,
                goal=1.5, holds=threads <= 1.5, note=note))
        for i, kind in enumerate(kinds):
            cpu_idle, cpu_busy = _median(idle_cpu[0][i]), _median(busy_cpu[0][i])
            ratio = cpu_busy / cpu_idle
            extras = busy_extras[0][i]
            pool = {True: "started", False: "not started"}.get(extras.get("numba_pool"), "not loaded")
            note = f"process CPU time {cpu_idle * 1e3:.2f} ms idle, {cpu_busy * 1e3:.2f} ms beside the busy " \
                   f"processes; CPU / wall {share(idle_cpu[0][i], idle_ours[i]):.2f} idle, " \
                   f"{share(busy_cpu[0][i], busy_ours[i]):.2f} beside them; {extras.get('threads')} OS threads " \
                   f"(idle BLAS pool included), numba thread pool {pool}"
            if idle_ref[i] and idle_cpu[1][i]:
                note += f"; reference tree {_median(busy_cpu[1][i]) / _median(idle_cpu[1][i]):.2f}x in CPU time"
            self.rows.append(_row(
                target=f"{kind} trial beside two busy BLAS processes: CPU-time slow-down (at most 1.5x)",
                case="under load", N=N, ours=cpu_busy, reference=cpu_idle, ratio=ratio, goal=1.5, holds=ratio <= 1.5,
                note=note))
        for i, kind in enumerate(kinds):
            ratio, control_slow = slow(busy_ours, idle_ours, i), slow(busy_ours, idle_ours, ctl + i)
            note = f"ours {_median(idle_ours[i]) * 1e3:.2f} ms without, {_median(busy_ours[i]) * 1e3:.2f} ms with; " \
                   f"{cores} cores: fair sharing alone gives {3 / min(cores, 3):.2f}x, the control got " \
                   f"{control_slow:.2f}x"
            ref_note = ""
            if idle_ref[i]:
                ref_note = f"; reference tree {slow(busy_ref, idle_ref, i):.2f}x ({_median(idle_ref[i]) * 1e3:.2f} " \
                           f"-> {_median(busy_ref[i]) * 1e3:.2f} ms)"
            elif ("loaded", kind) in ISSUE:
                ref_note = f"; issue 12 measured {ISSUE[('loaded', kind)]:.0f}x on e69e9ad"
            self.rows.append(_row(
                target=f"{kind} trial beside two busy BLAS processes: wall-time slow-down (at most 1.5x)",
                case="under load", N=N, ours=_median(busy_ours[i]), reference=_median(idle_ours[i]), ratio=ratio,
                goal=1.5, holds=ratio <= 1.5, note=note + ref_note))

    def import_and_first_trial(self) -> None:
        self.log("limits: import time and first trial")
        ours, ref = self.compare([{"kind": "import"}])
        self.rows.append(_row(
            target="import ratff_gym beyond its dependencies (at most 0.3 s)", case="import", ours=_median(ours[0]),
            reference=_median(ref[0]) if ref[0] else None, goal=0.3, holds=_median(ours[0]) <= 0.3,
            note="reference column: the reference tree's import time" if ref[0] else ""))
        if not self.config.cold_jit:
            return
        with tempfile.TemporaryDirectory() as cache:
            cold = run_worker(HERE, [{"kind": "first_trial"}], {"NUMBA_CACHE_DIR": cache})[0]
            warm = [run_worker(HERE, [{"kind": "first_trial"}], {"NUMBA_CACHE_DIR": cache})[0] for _ in range(2)]
        warm_s, warm_cpu = _median([w["seconds"] for w in warm]), _median([w["cpu_s"] for w in warm])
        self.rows.append(_row(
            target="first trial of a process, cold JIT cache (under 5 s; CPU time = an idle core's wall time)",
            case="first trial", ours=cold["cpu_s"], reference=warm_cpu, goal=5.0, holds=cold["cpu_s"] < 5.0,
            note=f"CPU time from an empty process: imports, env construction, compile; wall {cold['seconds']:.1f} s "
                 f"on this loaded machine; reference column: the same with the JIT cache warm (CPU; wall "
                 f"{warm_s:.1f} s)"))


def limits_table(rows: list[dict]) -> str:
    """The limits rows as a markdown table (times formatted, memory in MB).

    Parameters
    ----------
    rows : list of dict
        Rows with the keys of ``COLUMNS``.

    Returns
    -------
    str
    """
    from .report import fmt_num, fmt_time, markdown_table

    def value(r, key):
        v = r[key]
        if v is None:
            return "-"
        if r["case"] == "memory" and key == "ours":
            return f"{v:.0f} MB"
        return fmt_time(v)

    body = []
    for r in rows:
        holds = {True: "yes", False: "no", None: "-"}[r["holds"]]
        ratio = "-" if r["ratio"] is None else fmt_num(r["ratio"], 3, "x")
        at_most = r["case"] in ("memory", "under load", "BLAS threads", "import", "first trial")
        goal = "-" if r["goal"] is None else (f"<= {r['goal']:g}" if at_most else f">= {r['goal']:g}x")
        n = "" if r["N"] is None else f"{r['N']:,}"
        batch = "" if r["batch"] is None else str(r["batch"])
        body.append([r["target"], n, batch, value(r, "ours"), value(r, "reference"), ratio, goal, holds,
                     r["note"] or ""])
    return markdown_table(["target", "N", "batch", "ours", "reference", "ratio", "goal", "holds", "note"], body,
                          "lrrrrrrrl")
