"""A field-aware observation model: mu from the whole tactile force field, not from F_t / F_n.

Per point, in force space with the sensor's own noise, two pieces of Coulomb's law: every loaded
point bounds mu from below (|f_t,i| <= mu |f_n,i|, applied to per-point averages since the field
last changed), and a point that slips measures it (|f_t,i| = mu |f_n,i|). Which points slip is
read from how they answer a change of load (a sticking point follows the common increment, a
slipping one stays on its cap), and a patch that slides as a whole from its flat, steady ratio
after an event. The log-likelihood is tempered and evaluated on a mu grid. Only sensor data
enters. The model, its cues, its noise handling and its limits are described in
docs/field_model.md; the parameters in :class:`FieldModelConfig`.

The per-frame arithmetic runs compiled (:mod:`controllers.field_kernel`, numba) unless the model
is built with ``kernel="numpy"``: the numpy path here is the reference the tests compare it with.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import gammaincinv, log_ndtr

from controllers.contact import GraspContact, SensorContact
from controllers.errors import require

__all__ = ["KERNELS", "FieldModelConfig", "FieldObservationModel"]

#: The implementations of the per-frame arithmetic: compiled, or the numpy reference.
KERNELS = ("numba", "numpy")

_LOG2 = float(np.log(2.0))
_NEVER = 1 << 30  # a frame count that stands for "not since the contact began"


#: Upper bounds on the sizes that allocate memory or time per update (a config file is untrusted):
#: windows of frames (at 30 Hz, 1000 frames is half a minute) and the mu grid.
MAX_WINDOW_FRAMES = 1000
MAX_GRID_POINTS = 10_000


@dataclass
class _SensorState:
    ref: NDArray[np.float64]  # tangential vectors (N x 2) of the reference frame
    age: int
    score: NDArray[np.float64]  # per point, 0 = sticks ... 1 = slips
    # (F_n, ratio, band tangential sums, band normal sums, band point counts) of recent frames
    history: list[tuple[float, float, list[float], list[float], list[float]]] = field(default_factory=list)
    sliding: bool = False
    flat_run: int = 0  # consecutive frames whose field was flat
    since_varied: int = _NEVER  # frames since the field's ratio clearly varied over the patch
    varied_ratio: float = 0.0  # the patch's ratio on that frame
    since_event: int = _NEVER  # frames since the last slide event (see _slide_test)
    # the compiled path's form of the slide test's state (field_kernel.slide_test): the history as
    # rows, the counts and the varied ratio
    slide_hist: NDArray[np.float64] | None = None
    slide_counts: NDArray[np.int64] | None = None
    slide_varied: NDArray[np.float64] | None = None
    # the bound's window (see _bound_increment): per-point sums of |f_n| and of the tangential
    # vectors over the frames since the field last changed, and the previous frame's averages
    bound_sum_n: NDArray[np.float64] | None = None
    bound_sum_v: NDArray[np.float64] | None = None
    bound_count: int = 0
    bound_prev: tuple[NDArray[np.float64], NDArray[np.float64], int] | None = None


def _c(a: NDArray[Any]) -> NDArray[np.float64]:
    """``a`` as the compiled path's functions were compiled for: writable, C-ordered float64 (a frame
    replayed from a recording may be read-only, a sliced one strided: either would make numba
    compile another specialisation on the spot)."""
    if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=np.float64, order="C")


def _chi2_quantile(p: float, dof: int) -> float:
    """The chi-square distribution's p-quantile, as ``scipy.stats.chi2.ppf`` computes it (importing
    scipy.stats costs more than half a second; its special function does not)."""
    return float(2.0 * gammaincinv(dof / 2.0, p))


def _quantile(a: NDArray[np.float64], q: float) -> float:
    """``numpy.quantile(a, q)`` (its default linear method, bit for bit) by a partial sort of the
    two neighbours only: numpy's general path costs ten times more on a field's few hundred points."""
    n = len(a)
    v = (n - 1) * q
    lo = math.floor(v)
    hi = min(lo + 1, n - 1)
    part = np.partition(a, (lo, hi))
    x, y = part[lo], part[hi]
    g = v - lo
    d = y - x
    return float(y - d * (1.0 - g) if g >= 0.5 else x + d * g)


@dataclass(frozen=True, slots=True)
class FieldModelConfig:
    """The field-aware model's parameters (frozen; the model's state lives in
    :class:`FieldObservationModel`).

    Attributes:
        point_noise_n: the sensor's force noise per point and component [N].
        min_load_sigmas: points pressing with less than this many sigmas are left out.
        window_frames: frames between a reference field and the one compared with it.
        min_increment_sigmas: a window counts only if the common increment exceeds this many
            sigmas of the per-point noise.
        stick_fraction: share of loaded points (most heavily loaded first) the common increment
            is taken over.
        score_memory: weight of the previous score when a window updates it (0 = forget).
        slip_score: a point whose score exceeds this gets the equality term.
        tempering: multiplies the summed log-likelihood (1 = points independent).
        grid_points: mu values the likelihood is evaluated at; particles are interpolated.
        bound_margin_sigmas: a point's bound only penalises a mu it exceeds by more than this
            many sigmas of its residual.
        ring_ratio_fraction: a point scored as slipping gets the equality term only if its
            |f_t| / |f_n| is at least this fraction of the field's 95th-percentile ratio.
        bound_window_frames: the bound is applied to per-point averages over at most this many
            frames since the field last changed (1 = a bound per frame, as before: the true mu
            then fell below the 90 % band on 24 % of the standard suite's holding ticks with
            the risk-aware controller, 17 % with 30).
        bound_change_p: a frame whose deviation from the window's averages is this improbable
            under the noise (chi-square) starts a new window.
        bound_pull: weight of a weak equality term on the highest ratios (>= 0.9 x the 95th
            percentile) even without a slip verdict; 0 (the default) leaves the posterior open
            above its bound. On the standard evaluation suite 0.1 cut the drop rate with the
            paper's controller from 18 % to 5 % but doubled the grip ratio on the paper's
            scenarios (shake 1.4x -> 3.2x): a safety/gentleness trade-off left to the user.
    """

    point_noise_n: float = 0.0005
    min_load_sigmas: float = 4.0
    window_frames: int = 15
    min_increment_sigmas: float = 2.0
    stick_fraction: float = 0.3
    score_memory: float = 0.5
    slip_score: float = 0.5
    tempering: float = 0.2
    grid_points: int = 200
    bound_margin_sigmas: float = 2.0
    ring_ratio_fraction: float = 0.7
    bound_pull: float = 0.0
    slide_weight: float = 1.0
    slide_groups: int = 3
    slide_tolerance: float = 0.05
    slide_window_frames: int = 2
    slide_force_change: float = 0.03
    slide_min_ratio: float = 0.1
    slide_memory_frames: int = 15
    slide_max_noise: float = 0.3
    bound_window_frames: int = 30
    bound_change_p: float = 0.001

    def __post_init__(self) -> None:
        require(self.point_noise_n > 0.0, self, "point_noise_n", "> 0")
        require(self.min_load_sigmas >= 0.0, self, "min_load_sigmas", ">= 0")
        require(
            isinstance(self.window_frames, int) and 1 <= self.window_frames <= MAX_WINDOW_FRAMES,
            self,
            "window_frames",
            f"an int in 1..{MAX_WINDOW_FRAMES}",
        )
        require(self.min_increment_sigmas >= 0.0, self, "min_increment_sigmas", ">= 0")
        require(0.0 < self.stick_fraction <= 1.0, self, "stick_fraction", "in (0, 1]")
        require(0.0 <= self.score_memory < 1.0, self, "score_memory", "in [0, 1)")
        require(0.0 < self.slip_score < 1.0, self, "slip_score", "in (0, 1)")
        require(0.0 < self.tempering <= 1.0, self, "tempering", "in (0, 1]")
        require(
            isinstance(self.grid_points, int) and 8 <= self.grid_points <= MAX_GRID_POINTS,
            self,
            "grid_points",
            f"an int in 8..{MAX_GRID_POINTS}",
        )
        require(self.bound_margin_sigmas >= 0.0, self, "bound_margin_sigmas", ">= 0")
        require(0.0 <= self.ring_ratio_fraction <= 1.0, self, "ring_ratio_fraction", "in [0, 1]")
        require(0.0 <= self.bound_pull <= 1.0, self, "bound_pull", "in [0, 1]")
        require(self.slide_weight >= 0.0, self, "slide_weight", ">= 0")
        require(
            isinstance(self.slide_groups, int) and 2 <= self.slide_groups <= 64,
            self,
            "slide_groups",
            "an int in 2..64",
        )
        require(self.slide_tolerance >= 0.0, self, "slide_tolerance", ">= 0")
        require(
            isinstance(self.slide_window_frames, int) and 1 <= self.slide_window_frames <= MAX_WINDOW_FRAMES,
            self,
            "slide_window_frames",
            f"an int in 1..{MAX_WINDOW_FRAMES}",
        )
        require(self.slide_force_change > 0.0, self, "slide_force_change", "> 0")
        require(self.slide_min_ratio >= 0.0, self, "slide_min_ratio", ">= 0")
        require(self.slide_max_noise > 0.0, self, "slide_max_noise", "> 0")
        require(
            isinstance(self.slide_memory_frames, int) and 0 <= self.slide_memory_frames <= MAX_WINDOW_FRAMES,
            self,
            "slide_memory_frames",
            f"an int in 0..{MAX_WINDOW_FRAMES}",
        )
        require(
            isinstance(self.bound_window_frames, int) and 1 <= self.bound_window_frames <= MAX_WINDOW_FRAMES,
            self,
            "bound_window_frames",
            f"an int in 1..{MAX_WINDOW_FRAMES}",
        )
        require(0.0 < self.bound_change_p < 1.0, self, "bound_change_p", "in (0, 1)")


_PARAMETERS = frozenset(f.name for f in fields(FieldModelConfig))


class FieldObservationModel:
    """Per-point Coulomb model of the whole field with a dynamic slip cue (module docstring).

    ``FieldObservationModel(config)`` or ``FieldObservationModel(**parameters)`` (over the
    defaults of :class:`FieldModelConfig`). The parameters read as attributes of the model and
    are read-only there; assign :attr:`config` to change them (the history is kept). The
    per-sensor history since the contact began is the model's only state. ``kernel`` picks the
    implementation of the per-frame arithmetic (:data:`KERNELS`); the compiled one is loaded, or
    compiled, here rather than on the first tick.
    """

    name = "field"

    def __init__(
        self, config: FieldModelConfig | None = None, *, kernel: str = "numba", **parameters: Any
    ) -> None:
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {', '.join(KERNELS)}")
        base = config if config is not None else FieldModelConfig()
        self.config = replace(base, **parameters) if parameters else base
        self._state: dict[int, _SensorState] = {}
        self._kernel: Any = None
        if kernel == "numba":
            from controllers import field_kernel  # numba is imported only for the compiled path

            field_kernel.compile_kernel()
            self._kernel = field_kernel

    @property
    def kernel(self) -> str:
        """The implementation of the per-frame arithmetic (see :data:`KERNELS`)."""
        return "numpy" if self._kernel is None else "numba"

    @property
    def config(self) -> FieldModelConfig:
        return self._config

    @config.setter
    def config(self, config: FieldModelConfig) -> None:
        object.__setattr__(self, "_config", config)
        for name in _PARAMETERS:  # plain attributes, for the per-frame code's speed
            object.__setattr__(self, name, getattr(config, name))
        object.__setattr__(self, "_change_limits", {})
        # the compiled path's scalars, as floats (an int would compile another specialisation)
        noise = float(config.point_noise_n)
        constants = (config.min_load_sigmas * noise, noise**2, config.slip_score, config.ring_ratio_fraction,
                     config.bound_pull)  # fmt: skip
        object.__setattr__(self, "_frame_constants", tuple(float(c) for c in constants))
        object.__setattr__(self, "_noise_margin", (noise, float(config.bound_margin_sigmas)))
        object.__setattr__(self, "_flat_limit", _chi2_quantile(0.99, config.slide_groups - 1))
        object.__setattr__(self, "_varied_limit", _chi2_quantile(0.9999, config.slide_groups - 1))
        slide = (noise, config.slide_weight, config.slide_min_ratio, config.slide_tolerance,
                 config.slide_max_noise, self._flat_limit, self._varied_limit,
                 config.slide_force_change)  # fmt: skip
        object.__setattr__(self, "_slide_parameters", np.array(slide, dtype=np.float64))

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _PARAMETERS:
            raise AttributeError(f"{name} is a parameter of the frozen config: assign model.config instead")
        object.__setattr__(self, name, value)

    def __getattr__(self, name: str) -> Any:  # the parameters, for type checkers (set by the config setter)
        raise AttributeError(name)

    def __repr__(self) -> str:
        return f"FieldObservationModel({self._config!r}, kernel={self.kernel!r})"

    # -- the slip cue ------------------------------------------------------------------------
    def _loaded(self, s: SensorContact) -> NDArray[np.bool_]:
        return s.point_normal_n > self.min_load_sigmas * self.point_noise_n

    def slip_scores(self, index: int) -> NDArray[np.float64] | None:
        """Per-point slip scores of sensor ``index`` (None before its first frame)."""
        st = self._state.get(index)
        return None if st is None else st.score

    def sliding(self, index: int) -> bool:
        """Whether sensor ``index``'s latest frame passed the whole-patch sliding test."""
        st = self._state.get(index)
        return bool(st is not None and st.sliding)

    def forget(self, index: int | None = None) -> None:
        """Drop one sensor's (or every sensor's) history: a new contact starts afresh."""
        if index is None:
            self._state.clear()
        else:
            self._state.pop(index, None)

    def _update_scores(self, index: int, s: SensorContact) -> NDArray[np.float64]:
        st = self._state.get(index)
        if st is not None and len(st.score) == len(s.point_normal_n):
            st.age += 1
            if st.age < self.window_frames:
                return st.score
        v = (
            s.tangential_vectors[:, :2]
            if s.tangential_vectors is not None
            else np.zeros((len(s.point_normal_n), 2))
        )
        if st is None or len(st.score) != len(v):
            st = _SensorState(v.copy(), 0, np.zeros(len(v)))
            self._state[index] = st
            return st.score
        idx = np.flatnonzero(self._loaded(s))
        k = max(8, int(self.stick_fraction * len(idx)))
        if len(idx) >= k and s.tangential_vectors is not None:
            dv = v[idx] - st.ref[idx]
            top = np.argpartition(s.point_normal_n[idx], -k)[-k:]
            db = np.median(dv[top], axis=0)
            nb2 = float(db @ db)
            if nb2 > (self.min_increment_sigmas * self.point_noise_n) ** 2:
                follow = (dv @ db) / nb2
                evidence = np.clip(1.0 - follow, 0.0, 1.0)
                # a window's verdict counts in proportion to how clearly the increment stands
                # out of the noise of one point's increment (2 sigma^2 per component)
                reliability = nb2 / (nb2 + 8.0 * self.point_noise_n**2)
                keep = 1.0 - (1.0 - self.score_memory) * reliability
                st.score[idx] = keep * st.score[idx] + (1.0 - keep) * evidence
        st.ref = v.copy()
        st.age = 0
        return st.score

    def _ratio_variance(self, count: Any, normal_sum: Any, ratio: Any) -> Any:
        """Noise variance of sum|f_t| / sum|f_n| over ``count`` points (arrays or floats)."""
        return count * self.point_noise_n**2 * (1.0 + ratio * ratio) / (normal_sum * normal_sum)

    def _flatness(
        self, bt: list[float], bn: list[float], count: list[float], ratio: float
    ) -> tuple[float, float]:
        """(chi-square of the band ratios about ``ratio``, the largest band-ratio variance) for
        bands with tangential sums ``bt``, normal sums ``bn`` over ``count`` point-frames (a few
        bands: plain floats cost less than numpy calls here)."""
        tol2 = (self.slide_tolerance * ratio) ** 2
        stat = 0.0
        worst = -math.inf
        for t, n, c in zip(bt, bn, count, strict=True):
            rb = t / n
            var = self._ratio_variance(c, n, rb)
            stat += (rb - ratio) ** 2 / (var + tol2)
            worst = max(worst, var)
        return stat, worst

    def _slide_test(
        self, index: int, pn: NDArray[np.float64], pt: NDArray[np.float64]
    ) -> tuple[float, float] | None:
        """(ratio, its variance) if the patch slides as a whole (module docstring), else None.

        ``pn``, ``pt``: the loaded points' normal and de-biased tangential magnitudes.
        """
        st = self._state[index]
        st.sliding = False
        g = self.slide_groups
        if self._kernel is not None:
            return self._slide_test_compiled(st, pn, pt)
        fn, ft = float(pn.sum()), float(pt.sum())
        ratio = ft / fn
        if self.slide_weight == 0.0 or len(pn) < 4 * g or ratio < self.slide_min_ratio:
            st.history.clear()
            st.flat_run = 0
            return None
        bt, bn, bc = self._bands(pn, pt, g)
        hist = st.history
        hist.append((fn, ratio, bt, bn, bc))
        del hist[: -(self.slide_window_frames + 1)]
        stat, worst = self._flatness(bt, bn, bc, ratio)
        if np.sqrt(worst) > self.slide_max_noise * ratio:
            # too noisy to tell a flat field from a varied one: no verdict either way
            st.flat_run = 0
            return None
        st.since_varied += 1
        st.since_event += 1
        if stat > self._varied_limit:
            st.since_varied = 0
            st.varied_ratio = ratio
        if stat > self._flat_limit:
            st.flat_run = 0
            return None  # the ratio varies over the patch: it (partly) sticks
        st.flat_run += 1
        if len(hist) <= self.slide_window_frames or st.flat_run <= self.slide_window_frames:
            return None  # a contact's first frames, or one flat frame among varied ones, are no verdict
        # the window's frames together: a slide is steady, so their sums show flatness with half
        # the noise of one frame (a stuck field's rim-to-core variation stands out of it)
        tw = [sum(col) for col in zip(*(h[2] for h in hist), strict=True)]
        nw = [sum(col) for col in zip(*(h[3] for h in hist), strict=True)]
        cw = [sum(col) for col in zip(*(h[4] for h in hist), strict=True)]
        stat_w, _ = self._flatness(tw, nw, cw, sum(tw) / sum(nw))
        if stat_w > self._flat_limit:
            return None
        var_r = float(self._ratio_variance(len(pn), fn, ratio))
        # a sliding patch's ratio is mu: it holds still over the window whatever F_n does
        # (3 sigma of the difference of two frames' log ratio, plus the model tolerance). A
        # change of F_n below slide_force_change says nothing; one above it but within the
        # ratio's noise can pass for a slide (one count of the 2F-85 moves F_n far more)
        drift = 3.0 * np.sqrt(2.0 * var_r) / ratio + self.slide_tolerance
        fn0, r0 = hist[0][0], hist[0][1]
        dlr = float(np.log(ratio / r0))
        dlf = float(np.log(fn / fn0))
        steady_grip = abs(dlf) <= self.slide_force_change
        if steady_grip and dlr < -2.0 * drift:
            st.since_event = 0  # a flat patch whose ratio falls at a steady grip: mu is falling
        else:
            for h in hist[:-1]:
                dlr_k = abs(np.log(ratio / h[1]))
                dlf_k = abs(np.log(fn / h[0]))
                if dlf_k > self.slide_force_change and dlr_k > 0.5 * dlf_k:
                    st.since_event = _NEVER  # the ratio moved against the grip: it sticks
                    return None
                if dlr_k > drift:
                    return None  # the ratio moved with the load: no steady slide
            # the field went flat from a clearly varied one while the ratio rose (the load rose
            # until the whole patch reached its caps); a field that hovers about the flatness
            # limit at a steady ratio is no event
            just_flat = (
                st.flat_run <= self.slide_window_frames + 2
                and st.since_varied <= st.flat_run + 3
                and np.log(ratio / max(st.varied_ratio, 1e-12)) > drift
            )
            if not steady_grip or just_flat:
                # the grip changed and the ratio stayed, or the patch went flat under a rising load
                st.since_event = 0
        if st.since_event > self.slide_memory_frames:
            # flat and steady, long after anything happened: a patch left on its caps by an
            # earlier slide and stuck since looks the same, so it is no evidence
            return None
        st.sliding = True
        return ratio, var_r + (self.slide_tolerance * ratio) ** 2

    def _slide_test_compiled(
        self, st: _SensorState, pn: NDArray[np.float64], pt: NDArray[np.float64]
    ) -> tuple[float, float] | None:
        k = self._kernel
        rows, cols = self.slide_window_frames + 1, 2 + 3 * self.slide_groups
        if st.slide_counts is None or st.slide_varied is None:
            st.slide_counts = np.array([0, 0, _NEVER, _NEVER], dtype=np.int64)
            st.slide_varied = np.zeros(1)
        if st.slide_hist is None or st.slide_hist.shape != (rows, cols):  # new, or the config changed
            st.slide_hist = np.zeros((rows, cols))
            st.slide_counts[k.HIST_LEN] = 0
        sliding, ratio, var = k.slide_test(
            pn, pt, st.slide_hist, st.slide_counts, st.slide_varied, self.slide_groups,
            self.slide_window_frames, self.slide_memory_frames, self._slide_parameters,
        )  # fmt: skip
        st.sliding = bool(sliding)
        return (float(ratio), float(var)) if sliding else None

    def _bands(
        self, pn: NDArray[np.float64], pt: NDArray[np.float64], g: int
    ) -> tuple[list[float], list[float], list[float]]:
        """(tangential sums, normal sums, point counts) of ``g`` bands of the points by load (rim ...
        core), sized as numpy.array_split sizes them."""
        order = np.argsort(pn, kind="stable")  # ties (equal loads) in index order, as the kernel does
        ps, ts = pn[order], pt[order]
        size, extra = divmod(len(pn), g)
        bounds = [0]
        for k in range(g):
            bounds.append(bounds[-1] + size + (k < extra))
        bt = [float(ts[a:b].sum()) for a, b in itertools.pairwise(bounds)]
        bn = [float(ps[a:b].sum()) for a, b in itertools.pairwise(bounds)]
        bc = [float(b - a) for a, b in itertools.pairwise(bounds)]
        return bt, bn, bc

    # -- the bound ----------------------------------------------------------------------------
    def _bound(
        self, grid: NDArray[np.float64], pn: NDArray[np.float64], pt: NDArray[np.float64], frames: int
    ) -> NDArray[np.float64]:
        """Sum over points of the soft bound |f_t,i| <= mu |f_n,i| on ``grid``, for per-point
        magnitudes averaged over ``frames`` frames (their noise is sigma / sqrt(frames))."""
        k = self._kernel
        if k is not None:
            return np.asarray(
                k.points_bound(grid, pn, pt, float(frames), *self._noise_margin, k.LOG_NDTR_TABLE)
            )
        return self._bound_sum(grid, ((pn, pt, frames, 1.0),))

    def _bound_sum(
        self,
        grid: NDArray[np.float64],
        windows: tuple[tuple[NDArray[np.float64], NDArray[np.float64], int, float], ...],
    ) -> NDArray[np.float64]:
        """sum_k w_k bound(f_n, f_t averaged over n frames) over ``windows`` of (f_n, f_t, n, w_k),
        in one pass (see :meth:`_bound`; :meth:`_bound_reference` is the plain evaluation).

        A point only counts against a mu its force clearly exceeds. log 2 Phi is 0 at its
        argument 0 and capped there, so being inside the cone earns nothing (plain log Phi would
        reward every mu above the bound and push the estimate to mu_max); the margin keeps the
        noise of points sitting at their cap from creeping the bound up (a hair's violation is
        noise, not evidence). log 2 Phi(x) is >= 0 for x >= 0, so capped to 0 there, and < 0
        below: only the violating entries are evaluated.

        The argument x = (mu f_n - f_t) / s(mu) + margin, s(mu) = sigma sqrt((1 + mu^2) / n), rises
        with mu (its derivative has the sign of f_n + mu f_t), so a point violates its bound on a
        prefix of the grid: below the root of x = 0,
        mu* = (f_n f_t - c sqrt(f_n^2 + f_t^2 - c^2)) / (f_n^2 - c^2), c = margin sigma / sqrt(n)
        (for f_n > c; otherwise the whole grid is evaluated). Each point's prefix, one grid value
        longer for rounding, is evaluated and its entries with x < 0 are kept, as on the full grid:
        a held field violates on a few per cent of the grid x point matrix.
        """
        m = self.bound_margin_sigmas
        n_grid = len(grid)
        if len(windows) == 1:
            pn, pt, frames, weight = windows[0]
            nf = np.full(len(pn), float(frames))
            wf = None if weight == 1.0 else np.full(len(pn), weight)
        else:  # the windows' points side by side, each with its frame count and weight
            pn = np.concatenate([f[0] for f in windows])
            pt = np.concatenate([f[1] for f in windows])
            nf = np.concatenate([np.full(len(f[0]), float(f[2])) for f in windows])
            wf = np.concatenate([np.full(len(f[0]), f[3]) for f in windows])
        c = m * self.point_noise_n / np.sqrt(nf)
        den = pn * pn - c * c
        ok = den > 0.0
        root = np.sqrt(np.maximum(pn * pn + pt * pt - c * c, 0.0))
        root = np.where(ok, (pn * pt - c * root) / np.where(ok, den, 1.0), np.inf)
        counts = np.minimum(np.searchsorted(grid, root) + 1, n_grid)
        total = int(counts.sum())
        if total == 0:
            return np.zeros(n_grid)
        cols = np.repeat(np.arange(len(pn)), counts)
        rows = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        g = grid[rows]
        x = (g * pn[cols] - pt[cols]) / (self.point_noise_n * np.sqrt((1.0 + g * g) / nf[cols])) + m
        viol = x < 0.0
        if not viol.any():
            return np.zeros(n_grid)
        pen = log_ndtr(x[viol]) + _LOG2
        if wf is not None:
            pen *= wf[cols[viol]]
        return np.asarray(np.bincount(rows[viol], weights=pen, minlength=n_grid), dtype=np.float64)

    def _bound_reference(
        self, grid: NDArray[np.float64], pn: NDArray[np.float64], pt: NDArray[np.float64], frames: int
    ) -> NDArray[np.float64]:
        """:meth:`_bound` evaluated on every point and grid value (the reference it is tested against)."""
        sd = self.point_noise_n * np.sqrt((1.0 + grid * grid) / frames)[:, None]
        x = (grid[:, None] * pn[None, :] - pt[None, :]) / sd + self.bound_margin_sigmas
        viol = x < 0.0
        pen = np.zeros_like(x)
        pen[viol] = log_ndtr(x[viol]) + _LOG2
        return pen.sum(axis=1)

    def _change_limit(self, dof: int) -> float:
        lim = self._change_limits.get(dof)
        if lim is None:
            lim = self._change_limits[dof] = _chi2_quantile(1.0 - self.bound_change_p, dof)
        return lim

    def _bound_increment(
        self,
        grid: NDArray[np.float64],
        s: SensorContact,
        index: int,
        pn: NDArray[np.float64],
        pt: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """This frame's share of the bound's log-likelihood.

        A point's true force is the same on every frame while the field holds still; only the
        noise is new. Applying the bound to every frame anew treats each frame's noise as fresh
        evidence about one unknown per point (the Neyman-Scott trap): a point on its cap then
        exceeds its cap by 2-3 sigma somewhere in a few hundred frames, and the bound climbs
        above the true mu and stays there (on the standard suite the true mu fell below the 90 %
        band on 21-24 % of the holding ticks). So the bound is applied to the per-point averages
        over the frames since the field last changed (noise sigma / sqrt(n)), and each frame
        contributes the change of that window's bound: over a window the contributions add up to
        one bound on the averaged field. A window ends when the field changes beyond its noise
        (chi-square of the frame against the window's averages at ``bound_change_p``) or after
        ``bound_window_frames``; what it contributed stays, as evidence of its time.
        """
        v = s.tangential_vectors
        if v is None:  # no vectors to average: one bound per frame
            return self._bound(grid, pn, pt, 1)
        st = self._state[index]
        fn = s.point_normal_n
        floor, s2 = self._frame_constants[:2]  # as floats, whatever the config's types
        k = self._kernel
        if k is not None:
            fn, v = _c(fn), _c(v)
        if st.bound_sum_n is None or st.bound_sum_v is None or len(st.bound_sum_n) != len(fn):
            st.bound_sum_n, st.bound_sum_v = np.zeros(len(fn)), np.zeros(v.shape)
            st.bound_count, st.bound_prev = 0, None
        n = st.bound_count
        if n > 0:
            # does this frame belong to the window? chi-square of its deviation from the
            # window's averages (3 components a point, each of variance sigma^2 (1 + 1/n))
            if k is not None:
                d2, dof = k.window_deviation(fn, v, st.bound_sum_n, st.bound_sum_v, n, floor)
            else:
                mean_n = st.bound_sum_n / n
                m = (fn > floor) | (mean_n > floor)
                d2 = float(((fn[m] - mean_n[m]) ** 2).sum() + ((v[m] - st.bound_sum_v[m] / n) ** 2).sum())
                dof = 3 * int(m.sum())
            changed = dof > 0 and d2 / (s2 * (1.0 + 1.0 / n)) > self._change_limit(dof)
            if changed or n >= self.bound_window_frames:
                st.bound_sum_n[:] = 0.0
                st.bound_sum_v[:] = 0.0
                st.bound_count = n = 0
                st.bound_prev = None
        if k is not None:
            prev_pn, prev_pt, prev_n = st.bound_prev if st.bound_prev is not None else (pn, pt, 0)
            ll, pn_w, pt_w = k.window_bound(
                fn, v, st.bound_sum_n, st.bound_sum_v, n + 1, floor, s2, prev_pn, prev_pt, prev_n,
                grid, *self._noise_margin, k.LOG_NDTR_TABLE,
            )  # fmt: skip
            st.bound_count = n + 1
            st.bound_prev = (pn_w, pt_w, n + 1)
            return np.asarray(ll)
        st.bound_sum_n += fn
        st.bound_sum_v += v
        st.bound_count = n = n + 1
        mean_n = st.bound_sum_n / n
        loaded = mean_n > floor
        mv = st.bound_sum_v[loaded] / n
        pn_w = mean_n[loaded]
        pt_w = np.sqrt(np.maximum(np.einsum("ij,ij->i", mv, mv) - 2.0 * s2 / n, 0.0))
        prev = st.bound_prev
        st.bound_prev = (pn_w, pt_w, n)
        if prev is None:
            return self._bound(grid, pn_w, pt_w, n)
        return self._bound_sum(grid, ((pn_w, pt_w, n, 1.0), (*prev, -1.0)))

    # -- likelihood --------------------------------------------------------------------------
    def sensor_log_likelihood(
        self, grid: NDArray[np.float64], s: SensorContact, index: int = 0
    ) -> NDArray[np.float64]:
        score = self._update_scores(index, s)
        s2 = self.point_noise_n**2
        k = self._kernel
        if k is not None:
            grid = _c(grid)
            pn, pt, w = k.frame_points(
                _c(s.point_normal_n), _c(s.point_tangential_n), score, *self._frame_constants
            )
            if len(pn) < 3:
                return np.zeros_like(grid)
            ll = self._bound_increment(grid, s, index, pn, pt)
            k.equality_term(grid, pn, pt, w, self._noise_margin[0], ll)
        else:
            loaded = self._loaded(s)
            if int(loaded.sum()) < 3:
                return np.zeros_like(grid)
            pn = s.point_normal_n[loaded]
            pt = np.sqrt(np.maximum(s.point_tangential_n[loaded] ** 2 - 2.0 * s2, 0.0))
            w = score[loaded]
            # a slipping point sits on its cap, so it is among the highest ratios of the field; a
            # sticking point misjudged by a noisy window is usually not, and must not pull mu down
            ratio = pt / pn
            top = _quantile(ratio, 0.95)
            w = np.where((w > self.slip_score) & (ratio >= self.ring_ratio_fraction * top), w, 0.0)
            if self.bound_pull > 0.0:
                # a weak "the highest ratios may be on their cap" pull: without it a posterior that
                # is only bounded below drifts optimistic while the surface wets and nothing moves
                w = np.maximum(w, np.where(ratio >= 0.9 * top, self.bound_pull, 0.0))
            ll = self._bound_increment(grid, s, index, pn, pt)
            eq = np.flatnonzero(w)
            if len(eq):  # the points scored as slipping (a few): the equality term on their columns
                sd = self.point_noise_n * np.sqrt(1.0 + grid * grid)[:, None]
                z = (grid[:, None] * pn[eq][None, :] - pt[eq][None, :]) / sd
                ll -= 0.5 * ((z * z) * w[eq][None, :]).sum(axis=1)
        ll *= self.tempering
        slide = self._slide_test(index, pn, pt)
        if slide is not None:
            # one aggregate observation of the whole patch: not tempered like the points
            r, var = slide
            ll -= self.slide_weight * 0.5 * (grid - r) ** 2 / var
        return ll - ll.max()

    def log_likelihood(self, mu: NDArray[np.float64], contact: GraspContact) -> NDArray[np.float64]:
        k = self._kernel
        if k is not None:
            mu = _c(mu)
            grid = k.particle_grid(mu, self.grid_points)
        else:
            lo, hi = float(mu.min()), float(mu.max())
            grid = np.linspace(lo, max(hi, lo + 1e-9), self.grid_points)
        total = np.zeros(self.grid_points)
        for i, s in enumerate(contact.sensors):
            if s.in_contact:
                total += self.sensor_log_likelihood(grid, s, i)
            else:
                self.forget(i)
        return np.asarray(k.interpolate(mu, grid, total)) if k is not None else np.interp(mu, grid, total)
