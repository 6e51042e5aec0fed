"""Enumerated bad inputs to the single env and its building blocks: counts ValueErrors, accepted inputs
(each must give a usable env: a finite, non-diverged trial at theta = 0), crashes and hangs.

Run: ``PYTHONPATH=. python3 tests/fuzz_bad_inputs.py``.
"""

from __future__ import annotations

import signal as sg
import warnings

import control as ct
import numpy as np

from ratff_gym import plants
from ratff_gym.basis import Polynomial, Rational
from ratff_gym.env import FlexibleStageEnv as Env
from ratff_gym.tasks import TASKS

BAD_SCALARS = [None, "1e-8", "x", [1, 2], np.ones(3), 1j, float("nan"), float("inf"), -1.0, -1e-300, 1e300,
               True, {}, object()]


def cases() -> list[tuple[str, object]]:
    """(argument name, a callable that builds the env or object with one bad input)."""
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
    return out


def main() -> None:
    warnings.simplefilter("ignore")

    def alarm(*_):
        raise TimeoutError

    sg.signal(sg.SIGALRM, alarm)
    counts = {"ValueError": 0, "accepted (usable)": 0, "accepted (diverges)": 0, "crash": 0, "hang": 0}
    all_cases = cases()
    for name, make in all_cases:
        sg.alarm(30)
        try:
            env = make()
            if isinstance(env, Env):
                env.reset(seed=0)
                _, reward, _, _, info = env.step(np.zeros(env.action_space.shape))
                usable = not info["diverged"] and np.isfinite(reward) and np.isfinite(env.feedback_cost)
            else:
                usable = True  # a basis object: its use is checked by the env
            counts["accepted (usable)" if usable else "accepted (diverges)"] += 1
            if not usable:
                print("diverges:", name)
        except ValueError:
            counts["ValueError"] += 1
        except TimeoutError:
            counts["hang"] += 1
            print("hang:", name)
        except Exception as exc:  # noqa: BLE001 - counting what is not a ValueError is the point
            counts["crash"] += 1
            print("crash:", name, type(exc).__name__, str(exc)[:100])
        finally:
            sg.alarm(0)
    print(f"{len(all_cases)} inputs: {counts}")


if __name__ == "__main__":
    main()
