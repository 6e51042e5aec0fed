"""Flush-to-zero for subnormal floats during filtering (x86-64 Linux with glibc; elsewhere a no-op).

An IIR filter whose input has ended decays its state towards zero, through the subnormal range, where
x86 arithmetic is one to two orders of magnitude slower. With the SSE flags FTZ and DAZ set, subnormal
results and operands are treated as zero (values below 2.2e-308, far below anything physical here), and
the filter runs at full speed. The flags are per thread and are restored on exit; where they cannot be
set, ``ratff_gym.filters`` falls back to flushing the filter state between chunks.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform
import sys
from contextlib import contextmanager

_FTZ_DAZ = 0x8040  # MXCSR bits: flush to zero (15) and denormals are zero (6)
_MXCSR_OFFSET = 28  # byte offset of __mxcsr in glibc's x86-64 fenv_t (32 bytes)


class _FEnv(ctypes.Structure):
    _fields_ = [("raw", ctypes.c_uint8 * 32)]


def _load_libm():
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        return None
    if platform.libc_ver()[0] != "glibc":
        return None
    name = ctypes.util.find_library("m")
    if name is None:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


_LIBM = _load_libm()


def _get() -> _FEnv | None:
    env = _FEnv()
    return env if _LIBM.fegetenv(ctypes.byref(env)) == 0 else None


def _mxcsr(env: _FEnv) -> int:
    return int.from_bytes(bytes(env.raw[_MXCSR_OFFSET : _MXCSR_OFFSET + 4]), "little")


def _with_mxcsr(env: _FEnv, value: int) -> _FEnv:
    out = _FEnv()
    ctypes.memmove(ctypes.byref(out), ctypes.byref(env), ctypes.sizeof(_FEnv))
    out.raw[_MXCSR_OFFSET : _MXCSR_OFFSET + 4] = (ctypes.c_uint8 * 4)(*value.to_bytes(4, "little"))
    return out


def _probe() -> bool:
    """True when setting and restoring the flags demonstrably works in this process."""
    if _LIBM is None:
        return False
    try:
        env = _get()
        if env is None:
            return False
        before = _mxcsr(env)
        if _LIBM.fesetenv(ctypes.byref(_with_mxcsr(env, before | _FTZ_DAZ))) != 0:
            return False
        now = _get()
        ok = now is not None and (_mxcsr(now) & _FTZ_DAZ) == _FTZ_DAZ
        _LIBM.fesetenv(ctypes.byref(env))
        return ok and _mxcsr(_get()) == before
    except (OSError, AttributeError, ValueError):
        return False


AVAILABLE = _probe()


@contextmanager
def flush_denormals():
    """Within the block, subnormal floats are flushed to zero (yields True) where supported (else
    yields False and changes nothing). The previous floating-point environment is restored on exit."""
    if not AVAILABLE:
        yield False
        return
    env = _get()
    if env is None:
        yield False
        return
    _LIBM.fesetenv(ctypes.byref(_with_mxcsr(env, _mxcsr(env) | _FTZ_DAZ)))
    try:
        yield True
    finally:
        _LIBM.fesetenv(ctypes.byref(env))
