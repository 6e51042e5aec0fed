"""Generate ``run_block_fast`` of ``ratff_gym/_trial_kernel.py``: the trial kernel with every filter state
in a local variable (registers), for up to MAX_LOOP sections of S and SP and MAX_BINV sections of each
part of B^-1, one compiled function per mode (rational, linear, free signal). Run
``python tools/gen_trial_kernel.py`` after changing it; the output replaces the part of
``_trial_kernel.py`` between the GENERATED markers (``tests/test_kernels.py`` checks they agree)."""

from __future__ import annotations

import re
from pathlib import Path

MAX_LOOP = 6
#: Loop-section counts with a kernel of their own (each compiled on first use): the built-in stages
#: need 4, the random family up to 6.
LOOP_SIZES = (4, MAX_LOOP)
MAX_BINV = 2
TARGET = Path(__file__).resolve().parents[1] / "ratff_gym" / "_trial_kernel.py"


MODE_NAMES = {0: "rational", 1: "linear", 2: "free"}


def load(prefix: str, arr: str, n: int, count: str, ind: str) -> list[str]:
    """Coefficients of sections 0..n-1 into locals; sections beyond ``count`` are not read (zeros).

    Parameters
    ----------
    prefix : str
        Prefix of the local names (``{prefix}{s}b0`` .. ``{prefix}{s}a2`` for section s).
    arr : str
        Name of the kernel's (sections, 5) array of b0, b1, b2, a1, a2 per section.
    n : int
        Sections written out.
    count : str
        Name of the kernel variable holding the number of sections in use.
    ind : str
        Indentation of the lines.

    Returns
    -------
    list of str
        Source lines.
    """
    out = []
    for s in range(n):
        names = ", ".join(f"{prefix}{s}{c}" for c in ("b0", "b1", "b2", "a1", "a2"))
        values = ", ".join(f"{arr}[{s}, {j}]" for j in range(5))
        if s == 0:
            out.append(f"{ind}{names} = {values}")
        else:
            out += [f"{ind}{names} = 0.0, 0.0, 0.0, 0.0, 0.0", f"{ind}if {count} > {s}:",
                    f"{ind}    {names} = {values}"]
    return out


def zero(prefix: str, n: int, ind: str) -> list[str]:
    """The two states (z0, z1) of sections 0..n-1 set to zero, in one statement.

    Parameters
    ----------
    prefix : str
        Prefix of the local names.
    n : int
        Sections.
    ind : str
        Indentation of the lines.

    Returns
    -------
    list of str
        Source lines (one).
    """
    names = [f"{prefix}{s}z{j}" for s in range(n) for j in range(2)]
    return [f"{ind}{' = '.join(names)} = 0.0"]


def sections_in_use(bodies: list[list[str]], count: str, ind: str) -> list[str]:
    """The statements of each section's body; section s > 0 only runs when ``count`` > s.

    Parameters
    ----------
    bodies : list of list of str
        Statements per section, unindented.
    count : str
        Name of the kernel variable holding the number of sections in use.
    ind : str
        Indentation of the lines.

    Returns
    -------
    list of str
        Source lines.
    """
    out = []
    for s, body in enumerate(bodies):
        if s == 0:
            out += [ind + b for b in body]
        else:
            out.append(f"{ind}if {count} > {s}:")
            out += [ind + "    " + b for b in body]
    return out


def chain(prefix: str, n: int, count: str, src: str, dst: str, ind: str) -> list[str]:
    """One sample through the cascade of second-order sections (transposed direct form II).

    ``v = src``, then each section in use turns v into its output and updates its states, then ``dst = v``.

    Parameters
    ----------
    prefix : str
        Prefix of the sections' local names.
    n : int
        Sections written out.
    count : str
        Name of the kernel variable holding the number of sections in use.
    src : str
        Expression of the input sample.
    dst : str
        Target of the output sample.
    ind : str
        Indentation of the lines.

    Returns
    -------
    list of str
        Source lines.
    """
    bodies = [[f"y = {prefix}{s}b0 * v + {prefix}{s}z0",
               f"{prefix}{s}z0 = {prefix}{s}b1 * v - {prefix}{s}a1 * y + {prefix}{s}z1",
               f"{prefix}{s}z1 = {prefix}{s}b2 * v - {prefix}{s}a2 * y",
               "v = y"] for s in range(n)]
    return [f"{ind}v = {src}", *sections_in_use(bodies, count, ind), f"{ind}{dst} = v"]


def flush(prefix: str, n: int, ind: str) -> list[str]:
    """States below FLUSH_THRESHOLD set to zero (one helper call per state: fewer blocks to compile).

    Parameters
    ----------
    prefix : str
        Prefix of the sections' local names.
    n : int
        Sections.
    ind : str
        Indentation of the lines.

    Returns
    -------
    list of str
        Source lines, one per state.
    """
    names = [f"{prefix}{s}z{j}" for s in range(n) for j in range(2)]
    return [f"{ind}{name} = _ftz({name})" for name in names]


def steady(prefix: str, n: int, count: str, c: str, ind: str) -> list[str]:
    """The states of the cascade at rest under a constant input: each section in use passes c on times
    its DC gain (b0 + b1 + b2) / (1 + a1 + a2) and holds the states of that steady state.

    Parameters
    ----------
    prefix : str
        Prefix of the sections' local names.
    n : int
        Sections written out.
    count : str
        Name of the kernel variable holding the number of sections in use.
    c : str
        Expression of the constant input.
    ind : str
        Indentation of the lines.

    Returns
    -------
    list of str
        Source lines.
    """
    bodies = [[f"y = c * ({prefix}{s}b0 + {prefix}{s}b1 + {prefix}{s}b2) / (1.0 + {prefix}{s}a1 + {prefix}{s}a2)",
               f"{prefix}{s}z0 = y - {prefix}{s}b0 * c",
               f"{prefix}{s}z1 = {prefix}{s}b2 * c - {prefix}{s}a2 * y",
               "c = y"] for s in range(n)]
    return [f"{ind}c = {c}", *sections_in_use(bodies, count, ind)]


def generate_mode(mode: int, L: int) -> list[str]:
    """The register kernel of one mode (0 rational, 1 linear, 2 free) for at most L sections of S and of
    SP: each is compiled on its first use, so a process compiles only the kernels it runs.

    Parameters
    ----------
    mode : int
        0 (rational), 1 (linear) or 2 (free signal), the keys of ``MODE_NAMES``.
    L : int
        Sections of S and of SP the kernel holds in locals (one of ``LOOP_SIZES``).

    Returns
    -------
    list of str
        Source lines of the ``@njit`` function ``_fast_{mode name}_{L}``.
    """
    B = MAX_BINV
    rational, linear = mode == 0, mode == 1
    i1, i2, i3, i4 = " " * 4, " " * 8, " " * 12, " " * 16
    name = f"_fast_{MODE_NAMES[mode]}_{L}"
    src = [
        "@njit(cache=True, error_model=\"numpy\")",
        f"def {name}(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,",
        " " * (len(name) + 5) + "weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):",
        f'    """``run_block_fast`` for mode {MODE_NAMES[mode]}, at most {L} sections of S and of SP."""',
        "    rows, N = E.shape",
        "    has_noise = noise.shape[1] > 0",
        "    has_dist = dist.shape[1] > 0",
        "    per_sample_w = weight.shape[0] > 1",
        "    nS = S.shape[0]",
        "    nP = SP.shape[0]",
    ]
    if rational:
        src += ["    nC = causal.shape[1]", "    nA = anti.shape[1]"]
    src += load("s", "S", L, "nS", i1) + load("p", "SP", L, "nP", i1)
    src += ["    for i in range(rows):", "        th = theta[i]", "        f = F[i]", "        e_row = E[i]",
            "        y_row = Y[i]", "        ti = i if r.shape[0] > 1 else 0", "        r_row = r[ti]",
            "        sr_row = Sr[ti]"]
    if rational or linear:
        src += ["        n_cols = psi.shape[2]", "        psi_row = psi[i if psi.shape[0] > 1 else 0]"]
    if linear:
        src += ["        sp_row = sp_psi[i if sp_psi.shape[0] > 1 else 0]"]
    src += zero("s", L, i2) + zero("p", L, i2)
    if rational:
        src += ["        g = gain[i]", "        sec_c = causal[i]", "        sec_a = anti[i]"]
        src += load("c", "sec_c", B, "nC", i2) + load("a", "sec_a", B, "nA", i2)
        src += zero("c", B, i2) + zero("a", B, i2)
        src += [
            "        # backward: the anticausal part of B^-1 on x = (Psi_A r) theta_A, the input held at its last",
            "        # value beyond the window, then continued with zero input before it",
            "        x_end = 0.0",
            "        for j in range(n_cols):",
            "            x_end += psi_row[N - 1, j] * th[j]",
        ]
        src += steady("a", B, "nA", "x_end", i2)
        src += [
            "        countdown = FLUSH_EVERY",
            "        for k in range(N - 1, -1, -1):",
            "            x = 0.0",
            "            for j in range(n_cols):",
            "                x += psi_row[k, j] * th[j]",
        ]
        src += chain("a", B, "nA", "x", "f[k]", i3)
        src += ["            countdown -= 1", "            if countdown == 0:",
                "                countdown = FLUSH_EVERY"]
        src += flush("a", B, i4)
        src += ["        m = n_ext[i]", "        for j in range(m):"]
        src += chain("a", B, "nA", "0.0", "ext[j]", i3)
        src += ["        for j in range(m - 1, -1, -1):  # the causal part from rest, long before the window"]
        src += chain("c", B, "nC", "g * ext[j]", "ext[j]", i3)  # (the output is not needed)
        src += flush("c", B, i2)
    src += [
        "        acc = 0.0",
        "        peak = 0.0",
        "        finite = True",
        "        countdown = FLUSH_EVERY",
        "        for k in range(N):",
    ]
    if rational:
        src += chain("c", B, "nC", "g * f[k]", "fk", i3)
    elif linear:
        src += ["            fk = 0.0", "            for j in range(n_cols):",
                "                fk += psi_row[k, j] * th[j]"]
    else:
        src += ["            fk = th[k]"]
    src += ["            f[k] = fk", "            if fk - fk != 0.0:", "                finite = False",
            "            loop = 0.0"]
    if linear:  # SP f from the task's cached SP Psi r; only a disturbance is filtered
        src += ["            if has_dist and k >= delay_SP:"]
        src += chain("p", L, "nP", "dist[i, k - delay_SP]", "loop", i4)
        src += ["            for j in range(n_cols):", "                loop += sp_row[k, j] * th[j]"]
    else:
        src += ["            if k >= delay_SP:", "                force = f[k - delay_SP]",
                "                if has_dist:", "                    force += dist[i, k - delay_SP]"]
        src += chain("p", L, "nP", "force", "loop", i4)
    src += ["            if has_noise and k >= delay_S:"]
    src += chain("s", L, "nS", "noise_std * noise[i, k - delay_S]", "sv", i4)
    src += [
        "                loop += sv",
        "            ek = sr_row[k] - loop",
        "            e_row[k] = ek",
        "            y_row[k] = r_row[k] - ek",
        "            wk = weight[k] if per_sample_w else weight[0]",
        "            acc += wk * ek * ek",
        "            a = abs(ek)",
        "            if a > peak:",
        "                peak = a",
        "            countdown -= 1",
        "            if countdown == 0:",
        "                countdown = FLUSH_EVERY",
    ]
    src += flush("s", L, i4) + flush("p", L, i4) + (flush("c", B, i4) if rational else [])
    src += ["        cost[i] = acc", "        max_abs[i] = peak", "        f_finite[i] = finite"]
    return src


def generate() -> str:
    L, B = MAX_LOOP, MAX_BINV
    src = []
    for size in LOOP_SIZES:
        for mode in MODE_NAMES:
            src += generate_mode(mode, size) + ["", ""]
    entries = [f"    ({mode}, {size}): _fast_{MODE_NAMES[mode]}_{size}," for size in LOOP_SIZES for mode in MODE_NAMES]
    src += [
        "_FAST = {",
        *entries,
        "}",
        f"_LOOP_SIZES = {LOOP_SIZES}",
        "",
        "",
        "def run_block_fast(mode, psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,",
        "                   weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):",
        f'    """``run_block`` with the filter states in local variables: for at most {L} sections of S and of SP',
        f'    and {B} of each part of B^-1 (``fits_fast``); one compiled function per mode and loop size (the',
        '    smallest that holds S and SP). Generated by tools/gen_trial_kernel.py."""',
        "    need = max(S.shape[0], SP.shape[0])",
        "    size = next(n for n in _LOOP_SIZES if n >= need)",
        "    _FAST[mode, size](psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,",
        "                      weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext)",
        "",
        "",
        "def fits_fast(S, SP, causal, anti):",
        f'    """True when ``run_block_fast`` can run these filters (at most {L} loop and {B} B^-1 sections)."""',
        f"    return S.shape[0] <= {L} and SP.shape[0] <= {L} and causal.shape[1] <= {B} and anti.shape[1] <= {B}",
        "",
        "",
        f"FAST_LOOP_SECTIONS = {L}",
        f"FAST_BINV_SECTIONS = {B}",
    ]
    return "\n".join(src) + "\n"


START = "# --- GENERATED (tools/gen_trial_kernel.py) ---\n"
END = "# --- END GENERATED ---\n"


def regenerated(text: str) -> str:
    """``text`` (the kernel module) with its generated part replaced by :func:`generate`'s output.

    Without the GENERATED markers the part is appended.

    Parameters
    ----------
    text : str
        Source of ``ratff_gym/_trial_kernel.py``.

    Returns
    -------
    str
        The new source.
    """
    new = START + generate() + END
    if START in text:
        return re.sub(re.escape(START) + ".*?" + re.escape(END), lambda _: new, text, flags=re.S)
    return text.rstrip() + "\n\n\n" + new


def main() -> None:
    TARGET.write_text(regenerated(TARGET.read_text(encoding="utf-8")), encoding="utf-8")


if __name__ == "__main__":
    main()
