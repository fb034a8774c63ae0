"""A flight record's rows as CSV text, a whole block at once (compiled with numba).

The text is what :func:`couav.records._cell` gives cell by cell, byte for byte: a number rounded
to 9 decimals in Python's shortest ``repr`` (``1.5``, ``0.0``, ``-0.0``, ``1.23e-05``), an empty
cell where it is NaN. Numbers the compiled path does not spell the same way (at or above 1e6,
or whose 9th decimal is a tie that ``v * 1e9`` could round the other way) are spelled by Python
and copied in, as are text cells. Kept apart from :mod:`couav.records` so that a process that
only streams rows (an agent) never imports numba.
"""

from __future__ import annotations

import numba
import numpy as np

FAST_BELOW = 1e15  # |round(v, 9) * 1e9|: below it the compiled digits are repr's (< 1e6)


@numba.njit(cache=True)
def _digits(buf, pos, v, width):
    """Write ``v`` (>= 0) in decimal at ``pos``, zero-padded to ``width`` digits; the new pos."""
    n = 1
    w = v
    while w >= 10:
        w //= 10
        n += 1
    if n < width:
        n = width
    for k in range(n - 1, -1, -1):
        buf[pos + k] = 48 + v % 10
        v //= 10
    return pos + n


@numba.njit(cache=True)
def _number(buf, pos, k, neg):
    """Write the number ``k`` / 1e9 (|k| < FAST_BELOW) as ``repr`` spells it."""
    if neg:
        buf[pos] = 45  # '-'
        pos += 1
    a = -k if k < 0 else k
    if a == 0:
        buf[pos] = 48
        buf[pos + 1] = 46
        buf[pos + 2] = 48
        return pos + 3
    if a >= 100000:  # 1e-4 and above: fixed notation, the decimals without trailing zeros
        pos = _digits(buf, pos, a // 1000000000, 1)
        buf[pos] = 46
        pos += 1
        f = a % 1000000000
        if f == 0:
            buf[pos] = 48
            return pos + 1
        nd = 9
        while f % 10 == 0:
            f //= 10
            nd -= 1
        return _digits(buf, pos, f, nd)
    # below 1e-4: d[.ddd]e-XX, the significant digits of k without trailing zeros
    n = 1
    w = a
    while w >= 10:
        w //= 10
        n += 1
    exp = 9 - (n - 1)
    while a % 10 == 0:
        a //= 10
        n -= 1
    lead = a
    for _ in range(n - 1):
        lead //= 10
    buf[pos] = 48 + lead
    pos += 1
    if n > 1:
        buf[pos] = 46
        pos += 1
        rest = a
        scale = 1
        for _ in range(n - 1):
            scale *= 10
        pos = _digits(buf, pos, rest % scale, n - 1)
    buf[pos] = 101  # 'e'
    buf[pos + 1] = 45
    pos += 2
    return _digits(buf, pos, exp, 2)


@numba.njit(cache=True)
def _render(k, neg, codes, table, table_len, size):
    n, m = k.shape
    buf = np.empty(size, np.uint8)
    pos = 0
    for r in range(n):
        for c in range(m):
            if c:
                buf[pos] = 44
                pos += 1
            code = codes[r, c]
            if code >= 0:
                L = table_len[code]
                buf[pos : pos + L] = table[code, :L]
                pos += L
            else:
                pos = _number(buf, pos, k[r, c], neg[r, c])
        buf[pos] = 10
        pos += 1
    return buf[:pos]


def render(columns: list, cell) -> str:
    """The CSV lines (each ending in a newline) of equal-length ``columns`` (a numeric array,
    an object array, or None for an empty column), with ``cell`` (``records._cell``) spelling
    whatever is not a plain number."""
    n = len(next(c for c in columns if c is not None))
    m = len(columns)
    k = np.zeros((n, m), np.int64)
    neg = np.zeros((n, m), np.bool_)
    codes = np.full((n, m), -1, np.int32)
    strings: dict[str, int] = {"": 0}

    def code_of(s: str) -> int:
        return strings.setdefault(s, len(strings))

    for c, col in enumerate(columns):
        a = None if col is None else np.asarray(col)
        if a is None:
            codes[:, c] = 0
            continue
        if a.dtype.kind not in "biuf":  # text, objects: by Python, each value once
            seen: dict = {}
            codes[:, c] = [
                seen[x] if x in seen else seen.setdefault(x, code_of(cell(x))) for x in a.tolist()
            ]
            continue
        v = a.astype(float)
        with np.errstate(invalid="ignore", over="ignore"):
            y = v * 1e9
            r = np.rint(y)
            clear = np.abs(y - np.floor(y) - 0.5) > 4.0 * np.spacing(np.abs(y))
            fast = clear & (np.abs(r) < FAST_BELOW)
        k[fast, c] = r[fast].astype(np.int64)
        neg[:, c] = np.signbit(r) & fast
        codes[np.isnan(v), c] = 0
        for i in np.flatnonzero(~fast & ~np.isnan(v)).tolist():
            codes[i, c] = code_of(cell(float(v[i])))
    text = [s.encode() for s in strings]
    width = max(len(b) for b in text) or 1
    table = np.zeros((len(text), width), np.uint8)
    for i, b in enumerate(text):
        table[i, : len(b)] = np.frombuffer(b, np.uint8)
    table_len = np.array([len(b) for b in text], np.int64)
    size = n * (m * max(width + 1, 26) + 1)
    return _render(k, neg, codes, table, table_len, size).tobytes().decode()
