"""The compiled trial kernel (ratff_gym.kernels) against the scipy reference path of TrialRunner.

Every built-in stage and a few random stable two-mass loops; rational (stable, anti-stable real and
complex B^-1 poles), polynomial and free-signal bases; noise, disturbance and per-sample weights. The
kernel's e must equal the reference's to 1e-10 relative, with the same info.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import b_coefficients, rel_err

from ratff_gym import FlexibleStageEnv, FreeSignal, Polynomial, Rational, UnitCircleRootError, kernels, plants
from ratff_gym.loop import UnstableLoopError
from ratff_gym.trial import DIVERGED_VALUE, INFO_KEYS

TOL = 1e-10


def _pair(r, angle):
    return [r * np.exp(1j * angle), r * np.exp(-1j * angle)]


#: B^-1 poles of the rational test thetas: stable, an anti-stable real pole, an anti-stable complex pair,
#: two anti-stable real poles (a pair of real sections backward), and a slow anti-stable pole.
POLE_SETS = {
    "stable": [0.9, *_pair(0.6, 0.5)],
    "antistable_real": [1.5, *_pair(0.7, 0.4)],
    "antistable_pair": [0.5, *_pair(1.2, 0.3)],
    "two_antistable_real": [1.3, -2.0, 0.4],
    "slow_antistable": [1.002, 0.3, -0.1],
}


def _rational_theta(mass: float, Ts: float, poles) -> np.ndarray:
    return np.array([0.0, mass, 0.0, 0.0, *b_coefficients(poles, Ts)])


def _compare(env: FlexibleStageEnv, theta: np.ndarray, seed: int = 3) -> dict:
    """Kernel trial against the reference trial with the same generator state; returns the kernel info."""
    runner = env._runner
    env.reset(seed=seed)
    e, y, cost, reward, info = runner.run(theta, env._task, env.np_random)
    env.reset(seed=seed)
    e_ref, y_ref, cost_ref, reward_ref, info_ref = runner.run_reference(theta, env._task, env.np_random)
    # rtol on e plus an atol of 1e-12 of the feedback-only error: e is the difference S r - SP f, and a
    # feedforward that cancels most of S r (|S r| / |e| ~ 1e3) amplifies rounding in either term
    assert np.max(np.abs(e - e_ref)) <= TOL * np.max(np.abs(e_ref)) + 1e-12 * np.max(np.abs(env._task.Sr))
    assert rel_err(y, y_ref) <= TOL
    assert rel_err(info["f"], info_ref["f"]) <= TOL
    assert cost == pytest.approx(cost_ref, rel=1e-9)
    assert reward == pytest.approx(reward_ref, rel=1e-9)
    assert set(info) == set(info_ref) == set(INFO_KEYS)
    for key in ("needs_stable_inversion", "stable_inversion_used", "n_pre_needed", "n_post_needed",
                "n_pre_available", "n_post_available", "preactuation_truncated", "diverged"):
        assert info[key] == info_ref[key], key
        assert type(info[key]) is type(info_ref[key]), key
    assert info["inversion_tail"] == pytest.approx(info_ref["inversion_tail"], rel=1e-6, abs=1e-300)
    return info


@pytest.mark.parametrize("poles", POLE_SETS)
@pytest.mark.parametrize("stage", sorted(plants.STAGES))
def test_rational_kernel_equals_reference_on_every_stage(stage, poles):
    env = FlexibleStageEnv(stage=stage, noise_std=1e-8)
    mass = plants.WAFER.mass if stage != "bolder" else plants.BOLDER.mass
    info = _compare(env, _rational_theta(mass, env.Ts, POLE_SETS[poles]))
    assert info["needs_stable_inversion"] == (poles != "stable")


@pytest.mark.parametrize("stage", sorted(plants.STAGES))
@pytest.mark.parametrize("options", [{}, {"disturbance": True, "noise_std": 1e-7},
                                     {"weight": "ramp", "noise_std": 1e-8}], ids=["plain", "disturbance", "weight"])
def test_polynomial_and_free_signal_kernels_equal_reference(stage, options):
    options = dict(options)
    probe = FlexibleStageEnv(stage=stage)
    if options.get("weight") == "ramp":
        options["weight"] = np.linspace(0.0, 2.0, probe.N)
    mass = plants.WAFER.mass if stage != "bolder" else plants.BOLDER.mass
    env = FlexibleStageEnv(stage=stage, basis=Polynomial(), **options)
    _compare(env, np.array([0.0, mass, 0.0, 1e-9, 0.0]))
    env = FlexibleStageEnv(stage=stage, basis=FreeSignal(), **options)
    _compare(env, 3.0 * np.sin(np.linspace(0.0, 20.0, env.N)))
    env = FlexibleStageEnv(stage=stage, **options)
    _compare(env, _rational_theta(mass, env.Ts, POLE_SETS["antistable_pair"]))


def _random_stable_loops(count: int, seed: int = 11):
    """Two-mass plants (random masses, resonance, damping, sensor position) with a PID + lead + low-pass
    controller at a random crossover; only the loops that are stable are kept."""
    rng = np.random.default_rng(seed)
    loops = []
    while len(loops) < count:
        m1 = float(rng.uniform(1.0, 20.0))
        f_anti = float(rng.uniform(60.0, 250.0))
        system = plants.TwoMass.from_frequencies(m1, f_anti, f_anti * float(rng.uniform(1.1, 1.6)),
                                                 float(rng.uniform(0.005, 0.05)), float(rng.uniform(0.0, 0.8)))
        Ts = plants.WAFER_TS
        controller = plants.pid_lead_lowpass(float(rng.uniform(8.0, 30.0)), system.mass, Ts)
        try:
            env = FlexibleStageEnv(plant=system.plant(), controller=controller, Ts=Ts, noise_std=1e-8)
        except (UnstableLoopError, ValueError):
            continue
        loops.append((env, system.mass))
    return loops


@pytest.mark.parametrize("index", range(4))
def test_kernel_equals_reference_on_random_stable_loops(index):
    env, mass = _random_stable_loops(4)[index]
    for poles in ("stable", "antistable_real", "antistable_pair"):
        _compare(env, _rational_theta(mass, env.Ts, POLE_SETS[poles]), seed=index)
    polynomial = FlexibleStageEnv(plant=env._runner.loop.plant, controller=env.controller, Ts=env.Ts,
                                  basis=Polynomial(), noise_std=1e-8)
    _compare(polynomial, np.array([0.0, mass, 0.0, 1e-9, 0.0]), seed=index)


def test_generic_kernel_equals_the_register_kernel():
    """The generic kernel (any number of sections) and the generated one compute the same trial."""
    env = FlexibleStageEnv(noise_std=1e-8, disturbance=True)
    env.reset(seed=1)
    task, runner = env._task, env._runner
    thetas = np.stack([_rational_theta(plants.WAFER.mass, env.Ts, p) for p in POLE_SETS.values()])
    binv = kernels.inverse_denominators(env.basis, thetas, True, env.N)
    S, SP = runner._loop_sections()
    k = kernels.kernel_module()
    assert k.fits_fast(S.sections, SP.sections, binv.causal, binv.anti)
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((thetas.shape[0], env.N))
    dist = rng.standard_normal((thetas.shape[0], env.N))
    out = []
    for fn in (k.run_block, k.run_block_fast):
        E, Y, F = (np.empty((thetas.shape[0], env.N)) for _ in range(3))
        cost, peak, finite = np.empty(len(thetas)), np.empty(len(thetas)), np.empty(len(thetas), dtype=bool)
        fn(kernels.MODE_RATIONAL, task.Psi_r[None], np.zeros((1, 1, 1)), task.r[None], task.Sr[None],
           np.ascontiguousarray(thetas[:, :4]), binv.causal, binv.anti, binv.gain, binv.n_ext, S.sections, S.delay,
           SP.sections, SP.delay, np.ones(1), noise, 1e-8, dist, E, Y, F, cost, peak, finite,
           np.empty(int(binv.n_ext.max()) + 1))
        out.append((E, F, cost))
    for a, b in zip(*out, strict=True):
        assert rel_err(a, b) < 1e-13


def test_divergence_without_stable_inversion_matches_reference():
    env = FlexibleStageEnv(stable_inversion=False)
    theta = _rational_theta(plants.WAFER.mass, env.Ts, POLE_SETS["antistable_real"])
    env.reset(seed=0)
    obs, reward, *_, info = env.step(theta)
    env.reset(seed=0)
    e_ref, _, cost_ref, reward_ref, info_ref = env._runner.run_reference(theta, env._task, env.np_random)
    assert info["diverged"] and info_ref["diverged"]
    assert reward == reward_ref == -DIVERGED_VALUE
    assert info["cost"] == cost_ref == np.inf
    assert np.all(np.isfinite(obs["e"])) and np.all(np.abs(obs["e"]) <= DIVERGED_VALUE)
    assert not info["stable_inversion_used"] and info["n_pre_needed"] == 0


def test_pole_on_the_unit_circle_is_refused_and_the_env_stays_usable():
    env = FlexibleStageEnv()
    env.reset(seed=0)
    theta = _rational_theta(plants.WAFER.mass, env.Ts, [1.0 + 1e-12, 0.5, 0.2])
    with pytest.raises(UnitCircleRootError, match="unit circle"):
        env.step(theta)
    assert env.step(np.zeros(7))[1] == pytest.approx(-1.0)


def test_states_never_go_subnormal():
    """A long trial whose feedforward decays after the move (fast stable B^-1 poles): every value of f is
    zero or a normal float, because the kernel flushes tiny states."""
    r = FlexibleStageEnv().reference
    long_r = np.concatenate([r, np.full(60_000, r[-1])])
    env = FlexibleStageEnv(reference=long_r, basis=Rational())
    env.reset(seed=0)
    f = env.step(_rational_theta(plants.WAFER.mass, env.Ts, [0.3, -0.2, 0.1]))[4]["f"]
    tiny = np.finfo(float).tiny
    assert not np.any((f != 0.0) & (np.abs(f) < tiny))
    assert np.all(f[-1000:] == 0.0)  # decayed and flushed, not creeping through the subnormal range


def test_disabling_the_kernel_runs_the_reference_path(monkeypatch):
    env = FlexibleStageEnv(noise_std=1e-8)
    theta = _rational_theta(plants.WAFER.mass, env.Ts, POLE_SETS["antistable_pair"])
    env.reset(seed=2)
    e_ref = env._runner.run_reference(theta, env._task, env.np_random)[0]
    monkeypatch.setenv("RATFF_GYM_KERNEL", "0")
    assert not kernels.enabled()
    env.reset(seed=2)
    np.testing.assert_array_equal(env.step(theta)[0]["e"], e_ref)


def test_batch_rows_equal_single_trials():
    """run_batch over rows with different B^-1 (different numbers of anti-stable poles) equals one trial
    per row, exactly."""
    env = FlexibleStageEnv(noise_std=1e-8)
    thetas = np.stack([_rational_theta(plants.WAFER.mass, env.Ts, p) for p in POLE_SETS.values()])
    rngs = [np.random.default_rng(i) for i in range(len(thetas))]
    batch = env._runner.run_batch(thetas, env._task, rngs)
    for i, theta in enumerate(thetas):
        e, _, cost, _, info = env._runner.run(theta, env._task, np.random.default_rng(i))
        np.testing.assert_array_equal(batch.e[i], e)
        assert batch.info["cost"][i] == cost
        assert batch.info["n_pre_needed"][i] == info["n_pre_needed"]


@pytest.mark.parametrize("stable_inversion", [True, False])
def test_compiled_binv_sections_equal_the_python_rows(stable_inversion):
    """The batch's B^-1 set-up (``_row_sections`` compiled, ``binv_sections``) gives every row what the
    single env's plain Python ``_row_sections`` gives, bit for bit: random roots (real ones and conjugate
    pairs, stable and anti-stable, 0 to 5 in use), a pole at infinity, one on the unit circle, a NaN."""
    rng = np.random.default_rng(4)
    tau, cap, rows, m = 1e-3, 5000, 40, 5
    xi = np.zeros((rows, m), dtype=complex)
    count = rng.integers(0, m + 1, rows)
    lead = rng.uniform(0.5, 2.0, rows) * rng.choice([-1.0, 1.0], rows)
    for i in range(rows):
        poles = []
        while len(poles) < count[i]:
            mag = rng.uniform(0.2, 3.0)
            if len(poles) + 2 <= count[i] and rng.random() < 0.5:
                poles += _pair(mag, rng.uniform(0.1, 3.0))
            else:
                poles.append(mag * rng.choice([-1.0, 1.0]))
        xi[i, : count[i]] = (1.0 - 1.0 / np.array(poles, dtype=complex)) / tau  # p = 1 / (1 - tau xi)
    count[:3] = max(count[3], 1)
    xi[0, 0], xi[1, 0], xi[2, 0] = 1.0 / tau, (1.0 - 1.0 / 1.0) / tau, np.nan
    sections = np.zeros((2, rows, (m + 1) // 2, 5))
    sections[..., 0] = 1.0
    info = np.zeros((9, rows))
    mc, ma = kernels.kernel_module().binv_sections(xi, count, lead, tau, stable_inversion, cap, sections, info)
    most = [1, 1]
    for i in range(rows):
        row = kernels._row_sections(xi[i].tolist(), int(count[i]), float(lead[i]), tau, stable_inversion, cap)
        status, bad, gain, n_pre, n_post, n_ext, tail, unstable, causal, anti = row
        expected = [gain, n_pre, n_post, n_ext, tail, float(unstable), status, bad.real, bad.imag]
        np.testing.assert_array_equal(info[:, i], expected)
        most = [max(most[0], len(causal)), max(most[1], len(anti))]
        if status == 0:
            np.testing.assert_array_equal(sections[0, i, : len(causal)], causal)
            np.testing.assert_array_equal(sections[1, i, : len(anti)], anti)
    assert info[6, :3].tolist() == [1.0, 2.0, 3.0]
    assert (mc, ma) == tuple(most)


@pytest.mark.parametrize("disturbance", [False, True])
def test_a_generator_shared_by_rows_draws_them_in_row_order(disturbance):
    """Rows drawing from one generator (disturbance, then noise, row after row) equal the single env's
    trials drawn one after the other from a copy of it: the block's noise drawn at once (and, with a
    disturbance, row by row) keeps each row's draws in the order of the single env."""
    env = FlexibleStageEnv(noise_std=1e-7, disturbance=disturbance)
    env.reset(seed=5)
    thetas = np.stack([_rational_theta(plants.WAFER.mass, env.Ts, p) for p in POLE_SETS.values()])
    shared = np.random.default_rng(9)
    batch = env._runner.run_batch(thetas, env._task, [shared] * len(thetas))
    one_by_one = np.random.default_rng(9)
    for i, theta in enumerate(thetas):
        e, *_ = env._runner.run(theta, env._task, one_by_one)
        np.testing.assert_array_equal(batch.e[i], e)
    assert shared.standard_normal() == one_by_one.standard_normal()


@pytest.mark.parametrize("stable_inversion", [True, False])
def test_the_single_env_path_equals_the_batch_path_on_random_stages(stable_inversion):
    """The single env's packed kernel call (B^-1 of one row in plain Python, arguments packed once per
    task) and the batch path (run_batch, row 0) give the same trial bit for bit: e, y, f and every info
    entry, on random stages, with B of full and of lower degree (terms dropped), and B = 1."""
    rng = np.random.default_rng(11)
    for seed in range(4):
        env = FlexibleStageEnv(stage="random", plant_seed=seed, noise_std=1e-8, stable_inversion=stable_inversion)
        env.reset(seed=seed)
        runner, task = env._runner, env._task
        n_a = env.basis.n_a
        mass = env.stage_info["mass_kg"]
        for j, poles in enumerate(POLE_SETS.values()):
            theta = _rational_theta(mass, env.Ts, poles)
            theta[:n_a] *= 1 + 0.1 * rng.standard_normal(n_a)
            if j == 3:
                theta[-1] = 0.0  # B of lower degree
            if j == 4:
                theta[n_a:] = 0.0  # B = 1
            single = runner.run(theta, task, np.random.default_rng(j))
            batch = runner.run_batch(theta[None], task, [np.random.default_rng(j)]).single()
            for a, b in zip(single[:2], batch[:2], strict=True):
                np.testing.assert_array_equal(a, b)
            assert single[2:4] == batch[2:4]
            assert set(single[4]) == set(batch[4]) == set(INFO_KEYS)
            for key in INFO_KEYS:
                a, b = single[4][key], batch[4][key]
                if isinstance(a, np.ndarray):
                    np.testing.assert_array_equal(a, b)
                else:
                    assert a == b and type(a) is type(b), key
            if j < 3:
                binv = kernels.inverse_denominators(env.basis, theta[None], stable_inversion, env.N)
                row = kernels.row_inverse_denominator(env.basis, theta, stable_inversion, env.N)
                assert row[2] == binv.gain[0] and row[5] == binv.n_ext[0] and row[6] == binv.tail[0]
                np.testing.assert_array_equal(np.array(row[8]), binv.causal[0, : len(row[8])])
                np.testing.assert_array_equal(np.array(row[9]), binv.anti[0, : len(row[9])])


def test_the_single_env_path_refuses_bad_poles_as_the_batch_path_does():
    env = FlexibleStageEnv()
    env.reset(seed=0)
    runner, task = env._runner, env._task
    on_circle = _rational_theta(plants.WAFER.mass, env.Ts, [1.0 + 1e-12, 0.5, 0.2])
    at_infinity = np.array([0.0, plants.WAFER.mass, 0.0, 0.0, -env.Ts, 0.0, 0.0])  # B = 1 - tau xi
    for theta, error in ((on_circle, UnitCircleRootError), (at_infinity, ValueError)):
        messages = []
        for run in (lambda th: runner.run(th, task, np.random.default_rng(0)),
                    lambda th: runner.run_batch(th[None], task, [np.random.default_rng(0)])):
            with pytest.raises(error) as exc:
                run(theta)
            messages.append(str(exc.value))
        assert messages[0] == messages[1]


def test_generated_kernel_is_in_sync_with_its_generator():
    """The register kernels in ratff_gym/_trial_kernel.py are what tools/gen_trial_kernel.py generates."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("gen_trial_kernel", root / "tools" / "gen_trial_kernel.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    text = (root / "ratff_gym" / "_trial_kernel.py").read_text(encoding="utf-8")
    assert gen.regenerated(text) == text, "run python tools/gen_trial_kernel.py"


def test_trials_start_no_numba_thread_pool():
    """The kernels are serial: trials (single and batched) never start numba's thread pool, so parallel
    workers (one process per core) do not oversubscribe the cores."""
    from numba.np.ufunc import parallel

    env = FlexibleStageEnv(noise_std=1e-8)
    env.reset(seed=0)
    theta = _rational_theta(plants.WAFER.mass, env.Ts, POLE_SETS["antistable_pair"])
    env.step(theta)
    env._runner.run_batch(np.stack([theta, theta]), env._task, [np.random.default_rng(i) for i in range(2)])
    assert not parallel._is_initialized


def _other_threads_cpu_ticks() -> int:
    """CPU clock ticks (user + system) of this process's threads other than the main one, from /proc."""
    import os

    total = 0
    for tid in os.listdir("/proc/self/task"):
        if int(tid) == os.getpid():
            continue
        try:
            with open(f"/proc/self/task/{tid}/stat", encoding="ascii") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended
            continue
        total += int(fields[11]) + int(fields[12])
    return total


@pytest.mark.skipif(not __import__("os").path.isdir("/proc/self/task"), reason="per-thread CPU times from /proc")
def test_building_a_long_env_leaves_no_blas_thread_spinning():
    """Building the loop and the task (N = 1e5: (N, n) regressor products) would wake OpenBLAS worker
    threads, which spin for ~0.1 s after a call and take a core from the trials that follow (process CPU
    time about twice the wall time); the env makes those calls on one thread, so no other thread of the
    process runs while it is built or in the 0.2 s after."""
    import os
    import time

    from ratff_gym.references import default_move, fourth_order_reference

    r = fourth_order_reference(default_move(), 1.0 / 2500.0, pre=500)
    r = np.concatenate([r, np.full(100_000 - r.size, r[-1])])
    np.ones((400, 400)) @ np.ones((400, 400))  # wake the BLAS threads once, and let them fall asleep
    time.sleep(0.5)
    before = _other_threads_cpu_ticks()
    env = FlexibleStageEnv(reference=r, noise_std=1e-8)
    env.reset(seed=0)
    time.sleep(0.2)
    spent = (_other_threads_cpu_ticks() - before) / os.sysconf("SC_CLK_TCK")
    assert spent <= 0.02, f"other threads ran {spent:.3f} s of CPU while the env was built"


_FIRST_TRIAL = """
import sys
from pathlib import Path
import numpy as np
from ratff_gym import FlexibleStageEnv, Polynomial
cache = Path(sys.argv[1])
basis = Polynomial() if sys.argv[2] == "polynomial" else None
env = FlexibleStageEnv(noise_std=1e-8) if basis is None else FlexibleStageEnv(basis=basis, noise_std=1e-8)
print("built", sorted(p.name.split("-")[0] for p in cache.rglob("*.nbi")))
env.reset(seed=0)
env.step(np.zeros(env.basis.n_params))
print("stepped", sorted(p.name.split("-")[0] for p in cache.rglob("*.nbi")))
"""


@pytest.mark.parametrize("basis", ["rational", "polynomial"])
def test_a_first_trial_compiles_only_the_trial_kernel(tmp_path, basis):
    """What a fresh install's first trial waits for is what numba compiles: building the env compiles
    nothing (its one-off filtering runs in scipy, the same numbers) and the first step only the trial
    kernel's functions (each compiled function leaves an index file in the empty cache)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    env.pop("RATFF_GYM_KERNEL", None)
    out = subprocess.run([sys.executable, "-c", _FIRST_TRIAL, str(tmp_path), basis], env=env, capture_output=True,
                         text=True, timeout=600, check=True).stdout.splitlines()
    built, stepped = (eval(line.split(" ", 1)[1]) for line in out[-2:])  # noqa: S307 (a list of names we printed)
    assert built == []
    assert stepped and all(name.startswith("_trial_kernel.") for name in stepped), stepped


def _state(generator: np.random.Generator) -> str:
    """The bit generator's state as a comparable string (some states hold arrays)."""
    return repr({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in generator.bit_generator.state.items()})


@pytest.mark.parametrize("bit_generator", [np.random.PCG64, np.random.PCG64DXSM, np.random.Philox, np.random.SFC64,
                                           np.random.MT19937])
@pytest.mark.parametrize("n", [0, 1, 7, 10_001])
def test_compiled_noise_draws_are_numpys(bit_generator, n):
    """The trials' measurement noise, drawn in compiled code, is ``Generator.standard_normal``'s: the same
    numbers, and the generator left in the same state (the next draw agrees too), so every seed gives the
    trial it gave before; for every bit generator a user may seed the env with."""
    ours, numpys = np.random.Generator(bit_generator(7)), np.random.Generator(bit_generator(7))
    ours.random(3), numpys.random(3)  # a state in mid-stream
    drawn = np.full((1, n), np.nan)
    # the compiled draw itself (no fallback)
    kernels.kernel_module().standard_normal_rows(kernels.bit_generator_addresses([ours]), drawn)
    assert np.array_equal(drawn[0], numpys.standard_normal(n))
    assert _state(ours) == _state(numpys)
    assert ours.standard_normal() == numpys.standard_normal()
    kernels.standard_normal_rows([ours], drawn)  # the trials' entry point (compiled from COMPILED_NOISE_MIN on)
    assert np.array_equal(drawn[0], numpys.standard_normal(n))
    assert _state(ours) == _state(numpys)


class _OwnNormals(np.random.Generator):
    """A Generator subclass with its own standard_normal: drawn by that method, never by the kernel."""

    def standard_normal(self, size=None, dtype=np.float64, out=None):
        return super().standard_normal(size, dtype, out) if out is None else np.copyto(out, 0.5)


_BIT_GENERATORS = (np.random.PCG64, np.random.PCG64DXSM, np.random.Philox, np.random.SFC64, np.random.MT19937)


_ROWS = 6  # the rows of the block below
_FIRST_COMPILED = -(-kernels.COMPILED_NOISE_MIN // _ROWS)  # the least n that the block draws in compiled code


@pytest.mark.parametrize("n", [1, _FIRST_COMPILED - 1, _FIRST_COMPILED, _FIRST_COMPILED + 1,
                               kernels.COMPILED_NOISE_MIN, 2433])
@pytest.mark.parametrize("compiled", [True, False])
def test_batched_noise_draws_equal_per_row_draws(n, compiled):
    """All rows of a block drawn in one call equal each row's own ``standard_normal(n)``, for a mix of bit
    generators, sizes on both sides of ``COMPILED_NOISE_MIN`` (3 rows), a generator in two rows (drawn
    twice, in row order) and the generators' states afterwards; a Generator subclass keeps its own draw."""
    def generators():
        gs = [np.random.Generator(bg(11 + i)) for i, bg in enumerate(_BIT_GENERATORS)]
        return gs[:2] + [gs[2], gs[2]] + gs[3:]

    ours, numpys = generators(), generators()
    assert len(ours) == _ROWS
    drawn = np.full((len(ours), n), np.nan)
    kernels.standard_normal_rows(ours, drawn, compiled=compiled)
    expected = np.stack([g.standard_normal(n) for g in numpys])
    assert np.array_equal(drawn, expected)
    assert [_state(g) for g in ours] == [_state(g) for g in numpys]
    mixed = [ours[0], _OwnNormals(np.random.PCG64(3)), ours[1]]
    assert kernels.bit_generator_addresses(mixed) is None
    out = np.full((3, n), np.nan)
    kernels.standard_normal_rows(mixed, out, compiled=compiled)
    assert np.array_equal(out[1], np.full(n, 0.5))
    assert np.array_equal(out[[0, 2]], np.stack([numpys[0].standard_normal(n), numpys[1].standard_normal(n)]))
    with pytest.raises(ValueError, match="rngs: need one generator per row of out, got 2 for 3 rows"):
        kernels.standard_normal_rows(ours[:2], out)
