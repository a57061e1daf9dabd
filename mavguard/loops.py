"""Compiled inner loops of the setpoint selector (`mavguard.selector`), one decision per setpoint.

A selector decision is a few large array operations (the SVM's candidate kernel, the critic's
layers), which numpy does well, and many small ones on tens of numbers: a candidate's unit
coordinates, its distance, the order of the search, the pair rule along a path. In numpy each
small one is a call of a few microseconds, and a decision made about sixty of them; here each
group of them is one compiled loop. The large operations stay in numpy (its ``exp`` and ``tanh``
are vectorized; a compiled scalar loop is 5-10x slower at them).

Everything is float64 except the search's candidate kernel, which the caller runs in float32
(`search_rows32`). The formulas are the selector's and its certificate's (`mavguard.certificate`); they
round as the numpy expressions they replace, term for term, so a decision does not depend on
which one ran. Compiled on first use and cached on disk (numba ``cache=True``: next to this
file, else in the user's cache directory, or under ``NUMBA_CACHE_DIR``); `warm` compiles or loads
them all at once, so a daemon does that at start and not at its first setpoint.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, nogil=True, fastmath=False)  # no fastmath: the IEEE rounding of numpy, NaN stays NaN


@njit(**_JIT)
def _min(x, y):
    """``min`` that propagates NaN like ``np.minimum``: a NaN critic value never certifies."""
    if x != x or y != y:
        return np.nan
    return x if x < y else y


@njit(**_JIT)
def _unit(x, lo, span):
    """``2 (x - lo) / span - 1``: `box.unit_coordinates` (numba cannot call it) for every critic input."""
    return 2.0 * (x - lo) / span - 1.0


@njit(**_JIT)
def _kernel_unit(x, lo, scale):
    """A control as the SVM kernel maps it, ``(x - lo) scale - 1``, ``scale = 2 / span`` (the states:
    `FactoredKernel.state_unit`). It differs from `_unit` in the last bit of up to 14 % of the angles,
    which moves recorded decisions (tests/data/golden) by up to 8e-10: a change of decisions to make on purpose."""
    return (x - lo) * scale - 1.0


@njit(**_JIT)
def _put_row(out, o, row, lo, span):
    """``out[o]`` = ``row`` in the unit box."""
    for j in range(row.shape[0]):
        out[o, j] = _unit(row[j], lo[j], span[j])


@njit(**_JIT)
def _put_point(out, o, row, cidx, base, s, lo, span):
    """``out[o]`` = ``row`` with its controls at ``base + s (controls - base)``, in the unit box: a
    point on the segment from ``base`` to ``row`` (``s`` = 0 .. 1), the measured dimensions kept."""
    for j in range(row.shape[0]):
        out[o, j] = row[j]
    for q in range(cidx.shape[0]):
        j = cidx[q]
        out[o, j] = base[q] + s * (row[j] - base[q])
    for j in range(row.shape[0]):
        out[o, j] = _unit(out[o, j], lo[j], span[j])


@njit(**_JIT)
def pair(left, right, h, lipschitz):
    """The pair rule (`mavguard.certificate`): what the stretch between neighbours with
    ``|rbar|`` = ``left``, ``right``, ``h`` apart, clears."""
    return 0.5 * (left + right) - 0.5 * lipschitz * h


@njit(**_JIT)
def dec_row64(a, cidx, lo_c, scale_c, kt, w, b):
    """SVM decisions, in float64, of input ``a``'s controls (physical units) at each of the state
    rows whose state half is ``w`` ``(n_sv, n_rows)``. ``kt`` ``(n_sv, n_c + 2)``: the control
    factor, ``[u, |u|^2, 1] . kt[i] = -gamma |u - sv_i|^2``."""
    n_c = cidx.shape[0]
    u = np.empty(n_c)
    sq = 0.0
    for j in range(n_c):
        u[j] = _kernel_unit(a[cidx[j]], lo_c[j], scale_c[j])
        sq += u[j] * u[j]
    n_rows = w.shape[1]
    out = np.zeros(n_rows)
    for i in range(kt.shape[0]):
        e = 0.0
        for j in range(n_c):
            e += u[j] * kt[i, j]
        e += sq * kt[i, n_c] + kt[i, n_c + 1]
        k = math.exp(min(e, 0.0))  # -gamma |u - sv|^2 <= 0, against round-off
        for r in range(n_rows):
            out[r] += k * w[i, r]
    for r in range(n_rows):
        out[r] += b
    return out


@njit(**_JIT)
def candidates(a, cidx, line_t, anchor, noise):
    """The minimax candidates as rows: the request ``a``; ``a`` moved ``t`` of the way to the anchor
    in the controls, for each ``t`` in ``line_t``; ``a`` plus each row of ``noise`` in the controls."""
    n_line, n_c = line_t.shape[0], cidx.shape[0]
    cand = np.empty((1 + n_line + noise.shape[0], a.shape[0]))
    for i in range(cand.shape[0]):
        for j in range(a.shape[0]):
            cand[i, j] = a[j]
    for i in range(n_line):
        for q in range(n_c):
            c0 = a[cidx[q]]
            cand[1 + i, cidx[q]] = c0 + line_t[i] * (anchor[q] - c0)
    for i in range(noise.shape[0]):
        for q in range(n_c):
            cand[1 + n_line + i, cidx[q]] = a[cidx[q]] + noise[i, q]
    return cand


@njit(**_JIT)
def search_rows32(cand, cidx, lo_c, scale_c):
    """``[u, |u|^2, 1]`` in float32 of the candidates' controls (unit coordinates computed in
    float64), the left factor of the search's kernel matmul."""
    n, n_c = cand.shape[0], cidx.shape[0]
    xa = np.empty((n, n_c + 2), np.float32)
    for i in range(n):
        sq = 0.0
        for j in range(n_c):
            u = _kernel_unit(cand[i, cidx[j]], lo_c[j], scale_c[j])
            xa[i, j] = u
            sq += u * u
        xa[i, n_c] = sq
        xa[i, n_c + 1] = 1.0
    return xa


@njit(**_JIT)
def rank(dec32, b, cand, cidx, lo_c, hi_c):
    """The minimax search's order from its float32 decisions ``(n, n_rows)`` (column 0: the
    measured state): the worst decision and the distance from the request (row 0) of every
    candidate; the eligible candidates (controls in the box, valid at the measured state) whose
    worst case is valid, closest first; the others, best worst case first (stable orders); and
    the first of these without the request (whose end points the first critic call evaluates)."""
    n, n_rows, n_c = dec32.shape[0], dec32.shape[1], cidx.shape[0]
    worst, dist = np.empty(n), np.empty(n)
    robust, rest = np.zeros(n, np.bool_), np.zeros(n, np.bool_)
    for i in range(n):
        nominal = np.float64(dec32[i, 0]) + b
        low = nominal
        for r in range(1, n_rows):
            low = min(low, np.float64(dec32[i, r]) + b)
        worst[i] = low
        d2, inside = 0.0, True
        for j in range(n_c):
            v = cand[i, cidx[j]]
            d = v - cand[0, cidx[j]]
            d2 += d * d
            inside = inside and lo_c[j] <= v <= hi_c[j]
        dist[i] = math.sqrt(d2)
        if inside and nominal >= 0.0:
            if low >= 0.0:
                robust[i] = True
            else:
                rest[i] = True
    first = np.flatnonzero(robust)
    first = first[np.argsort(dist[first], kind="mergesort")]
    second = np.flatnonzero(rest)
    second = second[np.argsort(-worst[second], kind="mergesort")]
    return worst, dist, first, second, first[first > 0]


@njit(**_JIT)
def in_box(a, lo, hi):
    """Every coordinate of ``a`` within ``[lo, hi]`` (NaN is not)."""
    for j in range(a.shape[0]):
        if not (lo[j] <= a[j] <= hi[j]):
            return False
    return True


@njit(**_JIT)
def to_unit(rows, lo, span):
    """Physical rows to the unit box, as ``2 (x - lo) / (hi - lo) - 1`` (the critic's input)."""
    out = np.empty(rows.shape)
    for i in range(rows.shape[0]):
        _put_row(out, i, rows[i], lo, span)
    return out


@njit(**_JIT)
def pick_rows_unit(cand, idx, lo, span):
    """`to_unit` of the rows ``idx`` of ``cand``."""
    out = np.empty((idx.shape[0], cand.shape[1]))
    for i in range(idx.shape[0]):
        _put_row(out, i, cand[idx[i]], lo, span)
    return out


@njit(**_JIT)
def segments_unit(rows, n, cidx, anchor, path_s, lo, span, extra):
    """The points ``anchor + s (controls - anchor)`` of the segments of the first ``n`` rows, ``s``
    in ``path_s`` (0 = the anchor .. 1 = the row), the measured dimensions kept, ``(n (k + 1), dim)``,
    unit box; then the rows ``extra`` themselves (one critic call for both)."""
    m = path_s.shape[0]
    out = np.empty((n * m + extra.shape[0], rows.shape[1]))
    for i in range(n):
        for p in range(m):
            _put_point(out, i * m + p, rows[i], cidx, anchor, path_s[p], lo, span)
    for e in range(extra.shape[0]):
        _put_row(out, n * m + e, rows[extra[e]], lo, span)
    return out


@njit(**_JIT)
def seg_len(rows, cidx, anchor):
    """Length of each row's segment anchor → row in the controls (physical units)."""
    out = np.empty(rows.shape[0])
    for i in range(rows.shape[0]):
        d2 = 0.0
        for q in range(cidx.shape[0]):
            d = rows[i, cidx[q]] - anchor[q]
            d2 += d * d
        out[i] = math.sqrt(d2)
    return out


@njit(**_JIT)
def path_value(r, seg, lipschitz):
    """The pair rule on paths of signed ``rbar`` ``r`` ``(n, k + 1)`` of segments ``seg`` long: the
    smallest pair value over neighbours, and ``|rbar|`` at the end (``k = 0``: that alone)."""
    n, m = r.shape
    k = m - 1
    out = np.empty(n)
    for i in range(n):
        v = abs(r[i, k])
        if k > 0:
            h = seg[i] / k
            for p in range(k):
                v = _min(v, pair(abs(r[i, p]), abs(r[i, p + 1]), h, lipschitz))
        out[i] = v
    return out


@njit(**_JIT)
def segment_running(grid, a, cidx, anchor, lipschitz, bound):
    """Along the segment anchor → request ``a`` of ``|rbar|`` ``grid`` ``(k + 1,)``, ``k >= 1``: the
    running minimum of the pair rule (``running[j]`` covers pairs ``0 .. j``); ``m*``, the grid
    point up to which every pair clears ``bound``; the request's own path value; the segment's length."""
    k = grid.shape[0] - 1
    seg = seg_len(a.reshape(1, a.shape[0]), cidx, anchor)[0]
    running = np.empty(k)
    h = seg / k
    low, m_star = np.inf, k
    for p in range(k):
        low = _min(low, pair(grid[p], grid[p + 1], h, lipschitz))
        running[p] = low
        if not (low >= bound) and m_star == k:
            m_star = p
    return running, m_star, _min(low, grid[k]), seg


@njit(**_JIT)
def search_state(n):
    """The search's per-candidate records: path value and signed ``rbar`` (NaN: not evaluated),
    and whether the candidate's own path is still to walk."""
    return np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, np.bool_)


@njit(**_JIT)
def set_ends(idx, e, value, ends, pending, grid, running, seg, n_line, line_last, lipschitz, bound):
    """Record the critic's ``rbar`` ``e`` at candidates ``idx``. A line candidate (rows
    ``1 .. n_line``) lies on the request's segment: its path is the segment's grid up to the last
    point before it, then the pair (that point, its end). A perturbed one whose end clears
    ``bound`` becomes pending (its own path is walked). ``grid`` empty: Theorem 2 at the point."""
    k = grid.shape[0] - 1
    for q in range(idx.shape[0]):
        i = idx[q]
        ends[i] = e[q]
        value[i] = abs(e[q])
        if k < 1:
            continue
        if 1 <= i <= n_line:
            last = line_last[i]
            gap = (1.0 - i / (n_line + 1) - last / k) * seg
            tail = pair(grid[last], value[i], gap, lipschitz)
            before = running[last - 1] if last >= 1 else np.inf
            value[i] = _min(value[i], _min(before, tail))
        elif i > n_line:
            pending[i] = value[i] >= bound


@njit(**_JIT)
def unevaluated(order, start, value):
    """The candidates of ``order[start:]`` whose end point is not evaluated yet."""
    out = np.empty(order.shape[0] - start, np.int64)
    n = 0
    for p in range(start, order.shape[0]):
        if math.isnan(value[order[p]]):
            out[n] = order[p]
            n += 1
    return out[:n]


@njit(**_JIT)
def first_clear(order, start, value, pending, bound):
    """Position in ``order`` (from ``start``) of the first candidate that is pending or whose path
    value clears ``bound``; -1 if none."""
    for p in range(start, order.shape[0]):
        i = order[p]
        if pending[i] or value[i] >= bound:
            return p
    return -1


@njit(**_JIT)
def walk_points(order, start, pending, value, budget, cand, cidx, anchor, m_star, path_k, seg, lo, span):
    """The pending candidates of ``order[start:]`` to walk (at most ``budget``, the others count as
    uncertified: value -inf), and the inner points of each one's segment from the request's grid
    point ``m*`` (`certificate.PathMinima.walk`), at about the request's spacing, unit box. Returns
    ``(todo, points ((len(todo) (kk - 1), dim)), length, kk)``."""
    todo = np.empty(order.shape[0] - start, np.int64)
    n = 0
    for p in range(start, order.shape[0]):
        i = order[p]
        if pending[i] and n < budget:
            todo[n] = i
            n += 1
    for i in range(pending.shape[0]):
        if pending[i]:
            value[i] = -np.inf
            pending[i] = False
    todo = todo[:n]
    n_c = cidx.shape[0]
    g = np.empty(n_c)
    for q in range(n_c):
        g[q] = anchor[q] + (m_star / path_k) * (cand[0, cidx[q]] - anchor[q])  # the join point g_m*
    length = np.empty(n)
    longest = 0.0
    for t in range(n):
        d2 = 0.0
        for q in range(n_c):
            d = cand[todo[t], cidx[q]] - g[q]
            d2 += d * d
        length[t] = math.sqrt(d2)
        longest = max(longest, length[t])
    kk = min(path_k, max(1, math.ceil(path_k * longest / max(seg, 1e-12))))
    pts = np.empty((n * (kk - 1), cand.shape[1]))
    for t in range(n):
        for p in range(1, kk):
            _put_point(pts, t * (kk - 1) + p - 1, cand[todo[t]], cidx, g, p / kk, lo, span)
    return todo, pts, length, kk


@njit(**_JIT)
def walk_finish(todo, inner, length, kk, ends, value, grid, running, m_star, lipschitz):
    """The path value of each walked candidate: the request's segment up to ``m*`` (its pairs,
    ``running``), then the pairs along ``g_m* -> c`` of ``|rbar|`` ``grid[m*]``, ``inner``, the end."""
    prefix = running[m_star - 1] if m_star >= 1 else np.inf
    for t in range(todo.shape[0]):
        i = todo[t]
        end = abs(ends[i])
        h = length[t] / kk
        prev = grid[m_star]
        low = end
        for p in range(kk - 1):
            cur = abs(inner[t * (kk - 1) + p])
            low = _min(low, pair(prev, cur, h, lipschitz))
            prev = cur
        low = _min(low, pair(prev, end, h, lipschitz))
        value[i] = _min(low, prefix)


def warm() -> None:
    """Compile (or load from the cache) every loop with the types the selector passes."""
    f, i = np.zeros(3), np.arange(3, dtype=np.int64)
    rows, grid = np.zeros((2, 3)), np.ones(3)
    flags = np.zeros(2, np.bool_)
    pair(1.0, 1.0, 0.1, 0.5)
    dec_row64(f, i, f, f, np.zeros((2, 5)), np.zeros((2, 2)), 0.0)
    in_box(f, f, f)
    candidates(f, i[:2], f[:1], f[:2], rows)
    candidates(f, i[:2], f[:0], f[:2], np.empty((0, 0)))
    search_rows32(rows, i[:2], f[:2], f[:2])
    rank(np.zeros((2, 2), np.float32), 0.0, rows, i[:2], f[:2], f[:2])  # C-contiguous, as the matmul gives it
    to_unit(rows, f, grid)
    pick_rows_unit(rows, i[:1], f, grid)
    segments_unit(rows, 1, i[:2], f[:2], grid, f, grid, i[:1])
    seg_len(rows, i[:2], f[:2])
    path_value(rows, f[:2], 0.5)
    running, m_star, _, _ = segment_running(grid, f, i[:2], f[:2], 0.5, 0.1)
    search_state(2)
    value, ends = np.full(2, np.nan), np.full(2, np.nan)
    set_ends(i[:1], f[:1], value, ends, flags, grid, running, 1.0, 0, i, 0.5, 0.1)
    unevaluated(i[:2], 0, value)
    first_clear(i[:2], 0, value, flags, 0.1)
    todo, _, length, kk = walk_points(i[:2], 0, flags, value, 2, rows, i[:2], f[:2], m_star, 2, 1.0, f, grid)
    walk_finish(todo, f, length, kk, ends, value, grid, running, m_star, 0.5)
