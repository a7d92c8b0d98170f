"""The field-aware model's per-frame arithmetic compiled with numba: the same equations as the numpy
path of :class:`controllers.field_model.FieldObservationModel`, which stays the reference the tests
compare against.

On a field of a few hundred points the numpy path spends most of its time between operations
(some sixty calls per sensor and frame, each microseconds of dispatch). Here each piece is one call
that loops over the points once:

* :func:`frame_points`: the loaded points' magnitudes and their equality-term weights;
* :func:`window_deviation` and :func:`window_bound`: the bound's window of averaged frames, and
  the change of its bound on the mu grid;
* :func:`equality_term`: the slipping points' equality term;
* :func:`slide_test`: the whole-patch sliding test on the field's load bands;
* :func:`particle_grid` and :func:`interpolate`: the mu grid over the particles, and the
  likelihood interpolated from it to them (numpy.linspace and numpy.interp, bit for bit).

``log Phi(x)`` comes from :func:`log_ndtr`: on [-10, 0], where nearly all of a held field's
violations lie, a piecewise polynomial fitted to ``scipy.special.log_ndtr`` when the module is
imported (:data:`LOG_NDTR_TABLE`: a third of the cost of erfc and log, and within 8 units in the
last place of scipy's value on a dense sweep, which the tests check); below, from erfc and its
asymptotic series.

The functions are compiled on first use and cached on disk (numba's ``cache=True``);
:func:`compile_kernel` does that once per process, before a control loop's first tick.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.polynomial import chebyshev
from numpy.typing import NDArray
from scipy.special import log_ndtr as _scipy_log_ndtr

__all__ = [
    "LOG_NDTR_TABLE",
    "compile_kernel",
    "equality_term",
    "frame_points",
    "interpolate",
    "log_ndtr",
    "particle_grid",
    "points_bound",
    "slide_test",
    "window_bound",
    "window_deviation",
]

_SQRT1_2 = 1.0 / math.sqrt(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG2 = math.log(2.0)


#: The polynomial pieces of log Phi on [_TABLE_LO, 0]: intervals of width _TABLE_H, each a
#: polynomial of degree _TABLE_DEGREE in u in [-1, 1] across it (coefficients lowest first).
_TABLE_LO, _TABLE_H, _TABLE_DEGREE = -10.0, 0.25, 8


def _log_ndtr_table() -> NDArray[np.float64]:
    """Least-squares Chebyshev fits of log Phi on each interval (256 Chebyshev nodes), as monomials
    in u: log Phi is analytic there, so the coefficients fall by orders of magnitude per degree and
    Horner's rule on |u| <= 1 loses nothing to cancellation."""
    pieces = round(-_TABLE_LO / _TABLE_H)
    u = np.cos(np.pi * (np.arange(256) + 0.5) / 256)
    table = np.empty((pieces, _TABLE_DEGREE + 1))
    for i in range(pieces):
        centre = _TABLE_LO + (i + 0.5) * _TABLE_H
        fit = chebyshev.chebfit(u, _scipy_log_ndtr(centre + 0.5 * _TABLE_H * u), _TABLE_DEGREE)
        monomials = chebyshev.cheb2poly(fit)  # trailing zeros are trimmed: pad them back
        table[i] = 0.0
        table[i, : len(monomials)] = monomials
    return table


LOG_NDTR_TABLE = _log_ndtr_table()


@njit(cache=True)
def log_ndtr(x: float, table: NDArray[np.float64]) -> float:
    """log Phi(x), the standard normal's log CDF, for x <= 0 (``table``: :data:`LOG_NDTR_TABLE`).

    On [-10, 0] from the table's polynomial pieces; down to -20 from erfc (Phi(-20) is 3e-89, far
    from underflow); below, the asymptotic series of Mills' ratio to 8 terms, whose truncation
    error is under 15!! / 20^16 = 3e-15 relative there.
    """
    if x >= _TABLE_LO:
        i = min(int((x - _TABLE_LO) / _TABLE_H), table.shape[0] - 1)
        u = (x - (_TABLE_LO + (i + 0.5) * _TABLE_H)) / (0.5 * _TABLE_H)
        r = table[i, _TABLE_DEGREE]
        for k in range(_TABLE_DEGREE - 1, -1, -1):
            r = r * u + table[i, k]
        return r
    if x > -20.0:
        return math.log(0.5 * math.erfc(-x * _SQRT1_2))
    z = 1.0 / (x * x)
    term = 1.0
    s = 1.0
    for k in range(1, 9):
        term *= -(2 * k - 1) * z
        s += term
    return -0.5 * x * x - math.log(-x) - _HALF_LOG_2PI + math.log(s)


@njit(cache=True)
def _bound_add(grid, pn, pt, frames, weight, noise, margin, table, out):
    """out += weight * sum over points of min(log 2 Phi(x), 0) on ``grid``, with
    x = (mu f_n - f_t) / (sigma sqrt((1 + mu^2) / frames)) + margin, evaluated on each point's
    violating prefix of the grid (the root of x = 0 in closed form; see
    ``FieldObservationModel._bound_sum``, whose order of summation this follows)."""
    n_grid = grid.size
    c = margin * noise / math.sqrt(frames)
    inv_sd = np.empty(n_grid)  # 1 / the residual's sigma on the grid, the same for every point
    for j in range(n_grid):
        inv_sd[j] = 1.0 / (noise * math.sqrt((1.0 + grid[j] * grid[j]) / frames))
    for i in range(pn.size):
        fn = pn[i]
        ft = pt[i]
        den = fn * fn - c * c
        root = math.inf
        if den > 0.0:
            root = (fn * ft - c * math.sqrt(max(fn * fn + ft * ft - c * c, 0.0))) / den
        # the grid up to and including its first value >= the root (one beyond it, for rounding)
        for j in range(n_grid):
            x = (grid[j] * fn - ft) * inv_sd[j] + margin
            if x < 0.0:
                out[j] += weight * (log_ndtr(x, table) + _LOG2)
            if grid[j] >= root:
                break


@njit(cache=True)
def frame_points(point_normal, point_tangential, score, floor, s2, slip_score, ring_fraction, bound_pull):
    """(f_n, de-biased f_t, equality weight) of the points loaded above ``floor``.

    A point's weight is its slip score if that exceeds ``slip_score`` and its ratio f_t / f_n is at
    least ``ring_fraction`` of the field's 95th-percentile ratio (numpy.quantile's linear method),
    else 0; with ``bound_pull`` > 0, at least ``bound_pull`` where the ratio is >= 0.9 of it.
    """
    n = 0
    for i in range(point_normal.size):
        if point_normal[i] > floor:
            n += 1
    pn = np.empty(n)
    pt = np.empty(n)
    w = np.empty(n)
    ratio = np.empty(n)
    k = 0
    for i in range(point_normal.size):
        if point_normal[i] > floor:
            pn[k] = point_normal[i]
            pt[k] = math.sqrt(max(point_tangential[i] ** 2 - 2.0 * s2, 0.0))
            w[k] = score[i]
            ratio[k] = pt[k] / pn[k]
            k += 1
    if n == 0:
        return pn, pt, w
    v = (n - 1) * 0.95
    lo = math.floor(v)
    hi = min(lo + 1, n - 1)
    part = np.partition(ratio, lo)
    a = part[lo]
    b = a if hi == lo else part[lo + 1 :].min()
    g = v - lo
    d = b - a
    top = b - d * (1.0 - g) if g >= 0.5 else a + d * g
    for k in range(n):
        if not (w[k] > slip_score and ratio[k] >= ring_fraction * top):
            w[k] = 0.0
        if bound_pull > 0.0 and ratio[k] >= 0.9 * top:
            w[k] = max(w[k], bound_pull)
    return pn, pt, w


@njit(cache=True)
def window_deviation(fn, v, sum_n, sum_v, n, floor):
    """(squared deviation of this frame from the window's per-point averages over the points loaded
    in either, degrees of freedom: 3 per such point)."""
    d2 = 0.0
    points = 0
    for i in range(fn.size):
        mean_n = sum_n[i] / n
        if fn[i] > floor or mean_n > floor:
            d2 += (fn[i] - mean_n) ** 2
            for k in range(v.shape[1]):
                d2 += (v[i, k] - sum_v[i, k] / n) ** 2
            points += 1
    return d2, 3 * points


@njit(cache=True)
def window_bound(fn, v, sum_n, sum_v, n, floor, s2, prev_pn, prev_pt, prev_n, grid, noise, margin, table):
    """Add the frame (``fn``, ``v``) to the window's sums (in place; ``n`` frames after it), and
    return (the change of the window's bound on ``grid`` from ``prev_n`` frames' averages
    ``prev_pn``, ``prev_pt`` to this one's (``prev_n`` = 0: none), the loaded points' averaged f_n,
    their averaged and de-biased f_t)."""
    m = 0
    for i in range(fn.size):
        sum_n[i] += fn[i]
        for k in range(v.shape[1]):
            sum_v[i, k] += v[i, k]
        if sum_n[i] / n > floor:
            m += 1
    pn = np.empty(m)
    pt = np.empty(m)
    j = 0
    for i in range(fn.size):
        mean_n = sum_n[i] / n
        if mean_n > floor:
            acc = 0.0
            for k in range(v.shape[1]):
                mv = sum_v[i, k] / n
                acc += mv * mv
            pn[j] = mean_n
            pt[j] = math.sqrt(max(acc - 2.0 * s2 / n, 0.0))
            j += 1
    out = np.zeros(grid.size)
    _bound_add(grid, pn, pt, float(n), 1.0, noise, margin, table, out)
    if prev_n > 0:
        _bound_add(grid, prev_pn, prev_pt, float(prev_n), -1.0, noise, margin, table, out)
    return out, pn, pt


@njit(cache=True)
def points_bound(grid, pn, pt, frames, noise, margin, table):
    """The bound on ``grid`` of points whose magnitudes are averages over ``frames`` frames (a
    sensor without tangential vectors has no window: one frame)."""
    out = np.zeros(grid.size)
    _bound_add(grid, pn, pt, frames, 1.0, noise, margin, table, out)
    return out


@njit(cache=True)
def equality_term(grid, pn, pt, w, noise, out):
    """out -= 0.5 sum_i w_i z_i(mu)^2, z = (mu f_n - f_t) / (sigma sqrt(1 + mu^2)), over the points
    with w_i != 0 (in place)."""
    eq = np.flatnonzero(w)  # a few points
    if eq.size == 0:
        return
    for j in range(grid.size):
        g = grid[j]
        sd = noise * math.sqrt(1.0 + g * g)
        acc = 0.0
        for i in eq:
            z = (g * pn[i] - pt[i]) / sd
            acc += z * z * w[i]
        out[j] -= 0.5 * acc


@njit(cache=True)
def _bands(pn, pt, groups):
    """(tangential sums, normal sums, point counts) of ``groups`` bands of the points by f_n (rim ...
    core), sized as numpy.array_split sizes them."""
    order = np.argsort(pn, kind="mergesort")  # stable: ties in index order, as the numpy path does
    size, extra = divmod(pn.size, groups)
    bt = np.zeros(groups)
    bn = np.zeros(groups)
    bc = np.zeros(groups)
    a = 0
    for k in range(groups):
        b = a + size + (1 if k < extra else 0)
        for i in range(a, b):
            bt[k] += pt[order[i]]
            bn[k] += pn[order[i]]
        bc[k] = b - a
        a = b
    return bt, bn, bc


#: slide_test's integer state (a sensor's array of them): frames in its history, consecutive flat
#: frames, frames since the ratio clearly varied, frames since the last slide event; its float
#: state: the ratio on the frame it varied
HIST_LEN, FLAT_RUN, SINCE_VARIED, SINCE_EVENT = range(4)
VARIED_RATIO = 0
#: slide_test's parameters, in this order (floats): point noise, slide weight, minimum ratio,
#: tolerance, maximum noise, flatness limit, variation limit, force change
N_SLIDE_PARAMETERS = 8
NEVER = 1 << 30  # a frame count that stands for "not since the contact began"


@njit(cache=True, inline="always")
def _flatness(bt, bn, bc, ratio, noise, tolerance):
    """(chi-square of the band ratios about ``ratio``, the largest band-ratio variance)."""
    tol2 = (tolerance * ratio) ** 2
    stat = 0.0
    worst = -math.inf
    for k in range(bt.size):
        rb = bt[k] / bn[k]
        var = bc[k] * noise**2 * (1.0 + rb * rb) / (bn[k] * bn[k])
        stat += (rb - ratio) ** 2 / (var + tol2)
        worst = max(worst, var)
    return stat, worst


@njit(cache=True)
def slide_test(pn, pt, hist, state_i, state_f, groups, window, memory, params):
    """The whole-patch sliding test of ``FieldObservationModel._slide_test`` (its docstring and
    comments say why each step is there) on the loaded points' f_n and de-biased f_t.

    ``hist`` (window + 1 rows of [F_n, ratio, band tangential sums, band normal sums, band
    counts]), ``state_i`` and ``state_f`` (see :data:`HIST_LEN` ...) are the sensor's state,
    updated in place; ``params`` as :data:`N_SLIDE_PARAMETERS` says. Returns (sliding, ratio, its
    variance).
    """
    noise, weight, min_ratio, tolerance = params[0], params[1], params[2], params[3]
    max_noise, flat_limit, varied_limit, force_change = params[4], params[5], params[6], params[7]
    g = groups
    fn = pn.sum()
    ratio = pt.sum() / fn
    if weight == 0.0 or pn.size < 4 * g or ratio < min_ratio:
        state_i[HIST_LEN] = 0
        state_i[FLAT_RUN] = 0
        return False, 0.0, 0.0
    bt, bn, bc = _bands(pn, pt, g)
    n_hist = state_i[HIST_LEN]
    if n_hist == window + 1:  # keep the last window + 1 frames
        for r in range(window):
            hist[r, :] = hist[r + 1, :]
        n_hist -= 1
    row = hist[n_hist]
    row[0] = fn
    row[1] = ratio
    row[2 : 2 + g] = bt
    row[2 + g : 2 + 2 * g] = bn
    row[2 + 2 * g : 2 + 3 * g] = bc
    n_hist += 1
    state_i[HIST_LEN] = n_hist
    stat, worst = _flatness(bt, bn, bc, ratio, noise, tolerance)
    if math.sqrt(worst) > max_noise * ratio:
        state_i[FLAT_RUN] = 0
        return False, 0.0, 0.0
    state_i[SINCE_VARIED] += 1
    state_i[SINCE_EVENT] += 1
    if stat > varied_limit:
        state_i[SINCE_VARIED] = 0
        state_f[VARIED_RATIO] = ratio
    if stat > flat_limit:
        state_i[FLAT_RUN] = 0
        return False, 0.0, 0.0
    state_i[FLAT_RUN] += 1
    flat_run = state_i[FLAT_RUN]
    if n_hist <= window or flat_run <= window:
        return False, 0.0, 0.0
    tw = np.zeros(g)
    nw = np.zeros(g)
    cw = np.zeros(g)
    for r in range(n_hist):
        for k in range(g):
            tw[k] += hist[r, 2 + k]
            nw[k] += hist[r, 2 + g + k]
            cw[k] += hist[r, 2 + 2 * g + k]
    stat_w = _flatness(tw, nw, cw, tw.sum() / nw.sum(), noise, tolerance)[0]
    if stat_w > flat_limit:
        return False, 0.0, 0.0
    var_r = pn.size * noise**2 * (1.0 + ratio * ratio) / (fn * fn)
    drift = 3.0 * math.sqrt(2.0 * var_r) / ratio + tolerance
    dlr = math.log(ratio / hist[0, 1])
    dlf = math.log(fn / hist[0, 0])
    steady_grip = abs(dlf) <= force_change
    if steady_grip and dlr < -2.0 * drift:
        state_i[SINCE_EVENT] = 0
    else:
        for r in range(n_hist - 1):
            dlr_k = abs(math.log(ratio / hist[r, 1]))
            dlf_k = abs(math.log(fn / hist[r, 0]))
            if dlf_k > force_change and dlr_k > 0.5 * dlf_k:
                state_i[SINCE_EVENT] = NEVER
                return False, 0.0, 0.0
            if dlr_k > drift:
                return False, 0.0, 0.0
        just_flat = (
            flat_run <= window + 2
            and state_i[SINCE_VARIED] <= flat_run + 3
            and math.log(ratio / max(state_f[VARIED_RATIO], 1e-12)) > drift
        )
        if not steady_grip or just_flat:
            state_i[SINCE_EVENT] = 0
    if state_i[SINCE_EVENT] > memory:
        return False, 0.0, 0.0
    return True, ratio, var_r + (tolerance * ratio) ** 2


@njit(cache=True)
def particle_grid(mu, points):
    """``numpy.linspace(lo, max(hi, lo + 1e-9), points)`` over the particles' range [lo, hi]."""
    lo = mu[0]
    hi = mu[0]
    for x in mu:
        lo = min(lo, x)
        hi = max(hi, x)
    hi = max(hi, lo + 1e-9)
    step = (hi - lo) / (points - 1)
    grid = np.empty(points)
    for i in range(points):
        grid[i] = i * step + lo
    grid[points - 1] = hi
    return grid


@njit(cache=True)
def interpolate(x, grid, values):
    """``numpy.interp(x, grid, values)`` for a uniform ``grid`` (as numpy computes it when the grid
    is no longer than x: per-interval slopes, and the end values outside): the interval is found
    from the spacing instead of a binary search."""
    n = grid.size
    slopes = np.empty(n - 1)
    for i in range(n - 1):
        slopes[i] = (values[i + 1] - values[i]) / (grid[i + 1] - grid[i])
    inv_step = (n - 1) / (grid[n - 1] - grid[0])
    out = np.empty(x.size)
    for i in range(x.size):
        v = x[i]
        if math.isnan(v):
            out[i] = v
            continue
        if v < grid[0]:
            out[i] = values[0]
            continue
        if v > grid[n - 1]:
            out[i] = values[n - 1]
            continue
        j = min(max(int((v - grid[0]) * inv_step), 0), n - 1)
        while j > 0 and grid[j] > v:
            j -= 1
        while j < n - 1 and grid[j + 1] <= v:
            j += 1
        if j == n - 1 or grid[j] == v:
            out[i] = values[j]
            continue
        r = slopes[j] * (v - grid[j]) + values[j]
        if math.isnan(r):
            r = slopes[j] * (v - grid[j + 1]) + values[j + 1]
            if math.isnan(r) and values[j] == values[j + 1]:
                r = values[j]
        out[i] = r
    return out


_COMPILED = False


def compile_kernel() -> None:
    """Compile the functions (or load them from numba's disk cache) by running each once on a small
    field, so that a filter's first ticks do not pay for it (compiling takes seconds on a machine's
    first run). Once per process."""
    global _COMPILED
    if _COMPILED:
        return
    grid = np.linspace(0.1, 1.0, 8)
    fn = np.linspace(0.0, 0.01, 12)
    ft = 0.5 * fn
    v = np.zeros((12, 3))
    v[:, 0] = ft
    score = np.full(12, 0.9)
    pn, pt, w = frame_points(fn, ft, score, 0.002, 1e-6, 0.5, 0.7, 0.1)
    window_deviation(fn, v, fn.copy(), v.copy(), 1, 0.002)
    table = LOG_NDTR_TABLE
    out = window_bound(fn, v, fn.copy(), v.copy(), 2, 0.002, 1e-6, pn, pt, 1, grid, 1e-3, 2.0, table)[0]
    out += points_bound(grid, pn, pt, 1.0, 1e-3, 2.0, table)
    equality_term(grid, pn, pt, w, 1e-3, out)
    hist = np.zeros((3, 2 + 3 * 3))
    state_i = np.array([0, 0, NEVER, NEVER], dtype=np.int64)
    state_f = np.zeros(1)
    params = np.array([1e-3, 1.0, 0.1, 0.05, 0.3, 9.2, 18.4, 0.03])
    for _ in range(4):
        slide_test(pn, pt, hist, state_i, state_f, 3, 2, 15, params)
    log_ndtr(-30.0, table)
    interpolate(fn, particle_grid(fn, 8), out)
    _COMPILED = True
