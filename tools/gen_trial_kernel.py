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
DECORATOR = '@njit(cache=True, error_model="numpy")'


def cascade(L: int) -> list[str]:
    """The helper ``_cascade{L}``: one sample through at most L second-order sections (transposed direct
    form II), then the flush of tiny states when asked. Coefficients and states are tuples, so that the
    states live in registers once LLVM has inlined the helper into the kernel (an ordinary compiled
    function: typed once for every call site, not re-typed per site as an ``inline="always"`` one).

    Parameters
    ----------
    L : int
        Sections of the tuples (coefficients c[5 s .. 5 s + 4] = b0, b1, b2, a1, a2 of section s; states
        z[2 s], z[2 s + 1]).

    Returns
    -------
    list of str
        Source lines of the ``@njit`` function.
    """
    states = ", ".join(f"z{j}" for j in range(2 * L))
    src = [DECORATOR, f"def _cascade{L}(c, n, z, x, flush):",
           f'    """x through the first n (1 <= n <= {L}) sections (coefficients c, states z); returns the output',
           '    and the new states, those below FLUSH_THRESHOLD set to zero when ``flush`` (NaN and infinities',
           '    kept; z * (|z| >= T) + 0.0 is that select without a branch, -0.0 included)."""',
           f"    {states} = z"]
    for s in range(L):
        b = 5 * s
        body = [f"y = c[{b}] * x + z{2 * s}", f"z{2 * s} = c[{b + 1}] * x - c[{b + 3}] * y + z{2 * s + 1}",
                f"z{2 * s + 1} = c[{b + 2}] * x - c[{b + 4}] * y", "x = y"]
        if s == 0:
            src += ["    " + line for line in body]
        else:
            src += [f"    if n > {s}:"] + ["        " + line for line in body]
    src += ["    if flush:"]
    src += [f"        z{j} = z{j} * (abs(z{j}) >= FLUSH_THRESHOLD) + 0.0" for j in range(2 * L)]
    src += [f"    return x, ({states})"]
    return src


def tuple_helper(n: int) -> list[str]:
    """The helper ``_tuple{n}``: the n entries of a 1-d array as a tuple (typed once for every filter).

    Parameters
    ----------
    n : int
        Entries.

    Returns
    -------
    list of str
        Source lines of the ``@njit`` function.
    """
    return [DECORATOR, f"def _tuple{n}(a):", f'    """a[0], ..., a[{n - 1}] as a tuple."""',
            *as_tuple("t", "a", n, "    "), "    return t"]


def as_tuple(name: str, expr: str, n: int, ind: str) -> list[str]:
    """``name = (expr[0], ..., expr[n - 1])``, wrapped at 120 characters.

    Parameters
    ----------
    name : str
        Target.
    expr : str
        The indexed array expression (a 1-d array).
    n : int
        Entries.
    ind : str
        Indentation.

    Returns
    -------
    list of str
        Source lines.
    """
    lines, line = [], f"{ind}{name} = ("
    cont = ind + " " * (len(name) + 4)
    for j in range(n):
        item = f"{expr}[{j}]" + (", " if j < n - 1 else ")")
        if len(line) + len(item.rstrip()) > 116:
            lines.append(line.rstrip())
            line = cont
        line += item
    return lines + [line]


def steady(L: int, row: str, count: str, c: str, ind: str) -> list[str]:
    """The states (tuple ``zA``) of the cascade at rest under the constant input ``c``: each section in
    use passes c on times its DC gain (b0 + b1 + b2) / (1 + a1 + a2) and holds the states of that steady
    state; the states are built in the scratch ``ext`` (at least 2 L samples), outside any sample loop.

    Parameters
    ----------
    L : int
        Sections of the tuples.
    row : str
        The row's padded coefficient array (5 L entries).
    count : str
        Name of the variable holding the sections in use.
    c : str
        Expression of the constant input.
    ind : str
        Indentation.

    Returns
    -------
    list of str
        Source lines.
    """
    return [f"{ind}for j in range({2 * L}):", f"{ind}    ext[j] = 0.0", f"{ind}c = {c}",
            f"{ind}for s in range({count}):",
            f"{ind}    b0, b1, b2, a1, a2 = {row}[5 * s], {row}[5 * s + 1], {row}[5 * s + 2], {row}[5 * s + 3], "
            f"{row}[5 * s + 4]",
            f"{ind}    y = c * (b0 + b1 + b2) / (1.0 + a1 + a2)", f"{ind}    ext[2 * s] = y - b0 * c",
            f"{ind}    ext[2 * s + 1] = b2 * c - a2 * y", f"{ind}    c = y",
            *as_tuple("zA", "ext", 2 * L, ind)]


def generate_mode(mode: int, L: int) -> list[str]:
    """The register kernel of one mode (0 rational, 1 linear, 2 free) for at most L sections of S and of
    SP: each is compiled on its first use, so a process compiles only the kernels it runs. Coefficients
    come padded to L sections (5 L entries per filter) with the counts in use in ``counts`` = (sections of
    S, of SP, of the causal and of the anticausal part of B^-1, delay of S, delay of SP).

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
    rational, linear = mode == 0, mode == 1
    i2 = " " * 8
    name = f"_fast_{MODE_NAMES[mode]}_{L}"
    casc = f"_cascade{L}"
    src = [
        DECORATOR,
        f"def {name}(psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, SP, counts, weight, noise,",
        " " * (len(name) + 5) + "noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):",
        f'    """``run_block_fast`` for mode {MODE_NAMES[mode]}, at most {L} sections of S and of SP."""',
        "    rows, N = E.shape",
        "    has_noise = noise.shape[1] > 0",
        "    has_dist = dist.shape[1] > 0",
        "    per_sample_w = weight.shape[0] > 1",
        "    nS = counts[0]",
        "    nP = counts[1]",
        "    delay_S = counts[4]",
        "    delay_SP = counts[5]",
    ]
    if rational:  # no_flush: False as a plain bool (a literal False would compile the helper a second time)
        src += ["    nC = counts[2]", "    nA = counts[3]", "    no_flush = rows < 0"]
    src += [f"    cS = _tuple{5 * L}(S)", f"    cP = _tuple{5 * L}(SP)"]
    src += ["    zero = (" + ", ".join(["0.0"] * (2 * L)) + ")"]
    src += ["    for i in range(rows):", "        th = theta[i]", "        f = F[i]", "        e_row = E[i]",
            "        y_row = Y[i]", "        ti = i if r.shape[0] > 1 else 0", "        r_row = r[ti]",
            "        sr_row = Sr[ti]"]
    if rational or linear:
        src += ["        n_cols = psi.shape[2]", "        psi_row = psi[i if psi.shape[0] > 1 else 0]"]
    if linear:
        src += ["        sp_row = sp_psi[i if sp_psi.shape[0] > 1 else 0]"]
    src += ["        zS = zero", "        zP = zero"]
    if rational:
        src += ["        g = gain[i]", "        sec_c = causal[i]", "        sec_a = anti[i]"]
        src += [f"        cC = _tuple{5 * L}(sec_c)", f"        cA = _tuple{5 * L}(sec_a)"]
        src += [
            "        # backward: the anticausal part of B^-1 on x = (Psi_A r) theta_A, the input held at its last",
            "        # value beyond the window, then continued with zero input before it",
            "        x_end = 0.0",
            "        for j in range(n_cols):",
            "            x_end += psi_row[N - 1, j] * th[j]",
        ]
        src += steady(L, "sec_a", "nA", "x_end", i2)
        src += [
            "        countdown = FLUSH_EVERY",
            "        for k in range(N - 1, -1, -1):",
            "            x = 0.0",
            "            for j in range(n_cols):",
            "                x += psi_row[k, j] * th[j]",
            "            countdown -= 1",
            "            flush = countdown == 0",
            "            if flush:",
            "                countdown = FLUSH_EVERY",
            f"            f[k], zA = {casc}(cA, nA, zA, x, flush)",
            "        m = n_ext[i]",
            "        for j in range(m):",
            f"            ext[j], zA = {casc}(cA, nA, zA, 0.0, no_flush)",
            "        zC = zero",
            "        for j in range(m - 1, -1, -1):  # the causal part from rest, long before the window",
            f"            ext[j], zC = {casc}(cC, nC, zC, g * ext[j], j == 0)  # flushed after the last",
        ]
    src += [
        "        acc = 0.0",
        "        peak = 0.0",
        "        finite = True",
        "        countdown = FLUSH_EVERY",
        "        for k in range(N):",
        "            countdown -= 1",
        "            flush = countdown == 0",
        "            if flush:",
        "                countdown = FLUSH_EVERY",
    ]
    if rational:
        src += [f"            fk, zC = {casc}(cC, nC, zC, g * f[k], flush)"]
    elif linear:
        src += ["            fk = 0.0", "            for j in range(n_cols):",
                "                fk += psi_row[k, j] * th[j]"]
    else:
        src += ["            fk = th[k]"]
    src += ["            f[k] = fk", "            if fk - fk != 0.0:", "                finite = False",
            "            loop = 0.0"]
    if linear:  # SP f from the task's cached SP Psi r; only a disturbance is filtered
        src += ["            if has_dist and k >= delay_SP:",
                f"                loop, zP = {casc}(cP, nP, zP, dist[i, k - delay_SP], flush)",
                "            for j in range(n_cols):", "                loop += sp_row[k, j] * th[j]"]
    else:
        src += ["            if k >= delay_SP:", "                force = f[k - delay_SP]",
                "                if has_dist:", "                    force += dist[i, k - delay_SP]",
                f"                loop, zP = {casc}(cP, nP, zP, force, flush)"]
    src += [
        "            if has_noise and k >= delay_S:",
        f"                sv, zS = {casc}(cS, nS, zS, noise_std * noise[i, k - delay_S], flush)",
        "                loop += sv",
        "            ek = sr_row[k] - loop",
        "            e_row[k] = ek",
        "            y_row[k] = r_row[k] - ek",
        "            wk = weight[k] if per_sample_w else weight[0]",
        "            acc += wk * ek * ek",
        "            a = abs(ek)",
        "            if a > peak:",
        "                peak = a",
    ]
    src += ["        cost[i] = acc", "        max_abs[i] = peak", "        f_finite[i] = finite"]
    return src


def generate() -> str:
    L, B = MAX_LOOP, MAX_BINV
    src = []
    for size in LOOP_SIZES:
        src += cascade(size) + ["", ""] + tuple_helper(5 * size) + ["", ""]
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
        "def padded(sections: np.ndarray, width: int) -> np.ndarray:",
        '    """(..., m, 5) sections as (..., width) rows of coefficients, zeros after the m sections."""',
        "    flat = sections.reshape(sections.shape[:-2] + (-1,))",
        "    out = np.zeros(sections.shape[:-2] + (width,))",
        "    out[..., :flat.shape[-1]] = flat",
        "    return out",
        "",
        "",
        "def fast_kernel(mode, n_S, n_SP):",
        '    """The register kernel of ``mode`` for n_S sections of S and n_SP of SP (the smallest loop size that',
        '    holds both) and the width its padded coefficient rows need (5 per section)."""',
        "    need = max(n_S, n_SP)",
        "    size = next(n for n in _LOOP_SIZES if n >= need)",
        "    return _FAST[mode, size], 5 * size",
        "",
        "",
        "def run_block_fast(mode, psi, sp_psi, r, Sr, theta, causal, anti, gain, n_ext, S, delay_S, SP, delay_SP,",
        "                   weight, noise, noise_std, dist, E, Y, F, cost, max_abs, f_finite, ext):",
        f'    """``run_block`` with the filter states in local variables: for at most {L} sections of S and of SP',
        f'    and {B} of each part of B^-1 (``fits_fast``), through ``fast_kernel``\'s kernel (coefficients',
        '    padded here; ``ext`` at least 2 samples per section). Generated by tools/gen_trial_kernel.py."""',
        "    kernel, width = fast_kernel(mode, S.shape[0], SP.shape[0])",
        "    counts = np.array([S.shape[0], SP.shape[0], causal.shape[1], anti.shape[1], delay_S, delay_SP],",
        "                      dtype=np.int64)",
        "    if ext.shape[0] < 2 * width // 5:",
        "        ext = np.empty(2 * width // 5)",
        "    kernel(psi, sp_psi, r, Sr, theta, padded(causal, width), padded(anti, width), gain, n_ext,",
        "           padded(S, width), padded(SP, width), counts, weight, noise, float(noise_std), dist, E, Y, F, cost,",
        "           max_abs, f_finite, ext)",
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
