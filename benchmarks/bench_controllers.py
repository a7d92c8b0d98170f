"""Benchmark of the control tick and the particle filter (prints figures; last line is JSON).

    python benchmarks/bench_controllers.py [--ticks 3000] [--quick]

Figures, all from this one run on this machine:
* one full control tick: two 20x20 Tac3D frames -> contact metrics -> filter update (M=1000)
  -> controller step -> Robotiq command; median and p99;
* the filter update alone at M = 1000 and M = 10 000, and with the field-aware model (its compiled
  path, and its numpy reference path) against the paper's;
* in the same run, a literal per-particle Python loop of Algorithm 1 and a vectorised version
  built on filterpy's ``systematic_resample``, and the ratios against ours;
* the filter-versus-exact-grid posterior error on a fixed observation sequence (M = 1000).

Targets: tick median <= 0.2 ms and p99 <= 1 ms; vectorised >= 20x the literal loop; the field-aware
update <= 3x the paper filter's.
Timing is noisy on shared machines: compare the ratios, which come from the same run.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from controllers import (
    FilterConfig,
    GraspConfig,
    GraspController,
    PaperObservationModel,
    ParticleFilter,
    grasp_contact,
)
from controllers.field_model import FieldObservationModel
from controllers.reference import GridBayes, PaperParams, filterpy_step, literal_step, literal_step_numpy


def _frames(rng: np.random.Generator, fn: float, ft: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Two domed 20x20 fields with noise, integrals near (fn, ft)."""
    x = np.linspace(-1, 1, 20)
    xx, yy = np.meshgrid(x, x)
    p = np.clip(1 - xx**2 - yy**2, 0, None).ravel()
    p *= fn / p.sum()
    normals = np.stack([0.2 * xx.ravel(), 0.2 * yy.ravel(), np.ones(400)], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    out = []
    for _ in range(2):
        f = -p[:, None] * normals
        f[:, 0] += ft * p / fn
        f += rng.normal(0, 0.002, f.shape)
        out.append((f, normals))
    return out


def _time(fn, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = time.perf_counter_ns() - t0
    return out / 1e3  # us


def bench_tick(n_ticks: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    frames = [_frames(rng, 4.0 + 0.5 * np.sin(i / 10), 1.2) for i in range(64)]
    pf = ParticleFilter(PaperObservationModel(), FilterConfig(n_particles=1000), rng=np.random.default_rng(1))
    ctl = GraspController(GraspConfig(contact_threshold_n=0.3))
    ctl.start(40.0)
    state = {"i": 0, "w": 40.0}

    def tick():
        i = state["i"] = state["i"] + 1
        contact = grasp_contact(frames[i % 64])
        est = pf.update(contact)
        out = ctl.step(contact, est.mean, state["w"])
        state["w"] = out.command.width_mm

    _time(tick, 200)  # warm-up
    t = _time(tick, n_ticks)
    return {"tick_median_us": float(np.median(t)), "tick_p99_us": float(np.percentile(t, 99))}


def bench_filter(m: int, n: int) -> float:
    contact = grasp_contact(_frames(np.random.default_rng(2), 4.0, 1.2))
    pf = ParticleFilter(PaperObservationModel(), FilterConfig(n_particles=m), rng=np.random.default_rng(3))
    _time(lambda: pf.update(contact), 50)
    return float(np.median(_time(lambda: pf.update(contact), n)))


def bench_field_filter(m: int, n: int, kernel: str = "numba") -> float:
    """The field-aware model's update on a varying load (its slip cues keep per-sensor history), with
    its compiled per-frame arithmetic or the numpy reference."""
    rng = np.random.default_rng(5)
    contacts = [grasp_contact(_frames(rng, 4.0, 1.2 + 0.3 * np.sin(i / 5))) for i in range(64)]
    pf = ParticleFilter(
        FieldObservationModel(point_noise_n=0.002, kernel=kernel),
        FilterConfig(n_particles=m),
        rng=np.random.default_rng(3),
    )
    state = {"i": 0}

    def step() -> None:
        state["i"] += 1
        pf.update(contacts[state["i"] % 64])

    _time(step, 50)
    return float(np.median(_time(step, n)))


def _observation_sequence(n: int) -> list[tuple[float, float]]:
    """(F_n, F_t) of a grasp whose load and grip vary tick to tick, as in a hold with pouring."""
    rng = np.random.default_rng(6)
    fn = 4.0 + 0.5 * np.sin(np.arange(n) / 10)
    ft = 0.6 * 0.75 * fn + rng.normal(0, 0.05, n)
    return list(zip(fn.tolist(), ft.tolist(), strict=True))


def bench_same_work(m: int, n: int) -> dict[str, float]:
    """Ours, the literal loop and the filterpy-resampler variant on the same observation sequence.

    Each runs the whole sequence from the same prior; the time per tick includes the resampling
    each of them decides to do (about the same ticks, since the weights evolve alike).
    """
    p = PaperParams()
    seq = _observation_sequence(n)
    rng = np.random.default_rng(4)
    prior = rng.uniform(p.mu_min, p.mu_max, m)
    noise = rng.normal(0, 0.01, (n, m))
    offsets = rng.random(n)

    parts, weights = list(prior), [1.0 / m] * m
    n_lit = 0
    t0 = time.perf_counter()
    for k, (fn, ft) in enumerate(seq):
        parts, weights, _, r = literal_step(parts, weights, list(noise[k]), float(offsets[k]), fn, ft, p)
        n_lit += r
    lit = (time.perf_counter() - t0) / n * 1e6

    ap, aw = prior.copy(), np.full(m, 1.0 / m)
    t0 = time.perf_counter()
    for k, (fn, ft) in enumerate(seq):
        ap, aw, _, _ = literal_step_numpy(ap, aw, noise[k], float(offsets[k]), fn, ft, p)
    lit_np = (time.perf_counter() - t0) / n * 1e6

    np.random.seed(5)  # noqa: NPY002 (filterpy draws from the global state)
    ap, aw = prior.copy(), np.full(m, 1.0 / m)
    t0 = time.perf_counter()
    for k, (fn, ft) in enumerate(seq):
        ap, aw, _ = filterpy_step(ap, aw, noise[k], fn, ft, p)
    fpy = (time.perf_counter() - t0) / n * 1e6

    contacts = [grasp_contact([(np.array([[ft, 0.0, -fn]]), np.array([[0.0, 0.0, 1.0]]))]) for fn, ft in seq]
    pf = ParticleFilter(PaperObservationModel(), FilterConfig(n_particles=m), rng=np.random.default_rng(4))
    t0 = time.perf_counter()
    for contact in contacts:
        pf.update(contact)
    ours = (time.perf_counter() - t0) / n * 1e6
    return {
        "same_work_ticks": n,
        "same_work_ours_us": ours,
        "same_work_ours_resamples": pf.n_resamples,
        "literal_loop_m1000_us": lit,
        "literal_loop_resamples": n_lit,
        "filterpy_resample_m1000_us": fpy,
        "literal_loop_numpy_m1000_us": lit_np,
        "speedup_vs_literal": lit / ours,
        "speedup_vs_literal_numpy": lit_np / ours,
        "speedup_vs_filterpy_resampler": fpy / ours,
    }


def grid_error(seed: int = 0) -> dict[str, float]:
    sigma_o, sigma_p = 0.4, 0.02
    model = PaperObservationModel(sigma_o=sigma_o)
    pf = ParticleFilter(
        model, FilterConfig(n_particles=1000, sigma_p=sigma_p), rng=np.random.default_rng(seed)
    )
    grid = GridBayes(model, sigma_p=sigma_p, mu_min=0.05, mu_max=1.5)
    rng = np.random.default_rng(100 + seed)
    mean_err, std_rel = [], []
    for _ in range(60):
        fn = rng.uniform(2.0, 6.0)
        ft = max(0.6 * fn * 0.75 + rng.normal(0, sigma_o), 0.0)
        contact = grasp_contact(_frames(rng, fn, ft)[:1])
        est = pf.update(contact)
        g_mean, g_std = grid.update(contact)
        mean_err.append(abs(est.mean - g_mean))
        std_rel.append(abs(est.std - g_std) / g_std)
    return {
        "grid_mean_abs_err_max": float(np.max(mean_err)),
        "grid_mean_abs_err_median": float(np.median(mean_err)),
        "grid_std_rel_err_max": float(np.max(std_rel)),
        "grid_std_rel_err_median": float(np.median(std_rel)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (CI smoke run)")
    args = ap.parse_args()
    n = 300 if args.quick else args.ticks
    res: dict[str, float | str] = {"python": platform.python_version(), "numpy": np.__version__}
    res.update(bench_tick(n))
    print(
        f"control tick (2 frames -> metrics -> PF M=1000 -> command): median {res['tick_median_us']:.1f} us, "
        f"p99 {res['tick_p99_us']:.1f} us   (targets 200 / 1000 us)"
    )
    # the paper filter before and after the field-aware one: their ratio is read from one period
    paper = [bench_filter(1000, n)]
    res["filter_field_m1000_us"] = bench_field_filter(1000, n)
    paper.append(bench_filter(1000, n))
    res["filter_field_numpy_m1000_us"] = bench_field_filter(1000, max(n // 3, 50), kernel="numpy")
    res["filter_m1000_us"] = float(np.mean(paper))
    res["filter_m10000_us"] = bench_filter(10000, max(n // 5, 50))
    res["field_vs_paper_x"] = res["filter_field_m1000_us"] / res["filter_m1000_us"]
    res["field_numpy_vs_paper_x"] = res["filter_field_numpy_m1000_us"] / res["filter_m1000_us"]
    res["field_vs_paper_ok"] = str(res["field_vs_paper_x"] <= 3.0)
    print(
        f"filter update: M=1000 {res['filter_m1000_us']:.1f} us, M=10000 {res['filter_m10000_us']:.1f} us; "
        f"field-aware model, M=1000: {res['filter_field_m1000_us']:.1f} us = "
        f"{res['field_vs_paper_x']:.1f}x the paper filter (target <= 3); with its numpy reference path "
        f"{res['filter_field_numpy_m1000_us']:.1f} us = {res['field_numpy_vs_paper_x']:.1f}x"
    )
    res.update(bench_same_work(1000, 60 if args.quick else 300))
    print(
        f"same observation sequence, M=1000, {res['same_work_ticks']} ticks: ours "
        f"{res['same_work_ours_us']:.0f} us/tick ({res['same_work_ours_resamples']} resamples); literal "
        f"per-particle loop {res['literal_loop_m1000_us']:.0f} us/tick ({res['literal_loop_resamples']} "
        f"resamples) -> {res['speedup_vs_literal']:.1f}x; the same loop over numpy arrays element by "
        f"element {res['literal_loop_numpy_m1000_us']:.0f} us/tick -> {res['speedup_vs_literal_numpy']:.1f}x "
        f"(target >= 20x); vectorised with filterpy's "
        f"systematic_resample {res['filterpy_resample_m1000_us']:.0f} us/tick -> "
        f"{res['speedup_vs_filterpy_resampler']:.1f}x"
    )
    res.update(grid_error())
    print(
        "filter vs exact grid posterior (M=1000, 60 ticks): "
        f"mean |err| max {res['grid_mean_abs_err_max']:.4f} "
        f"(median {res['grid_mean_abs_err_median']:.4f}); std rel err max {res['grid_std_rel_err_max']:.2f} "
        f"(median {res['grid_std_rel_err_median']:.2f})"
    )
    res["targets_met"] = str(
        res["tick_median_us"] <= 200 and res["tick_p99_us"] <= 1000 and res["speedup_vs_literal"] >= 20
    )
    print(json.dumps(res))


if __name__ == "__main__":
    main()
