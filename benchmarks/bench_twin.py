"""Benchmark of the PyBullet twin: cost of a twin step and the headless real-time factor of a grasp,
side by side with bare PyBullet stepping of the same scene (same bodies, same rate) in the same run:
the twin as it runs (the compiled tactile kernel, the steps between frames through PyBullet's C API
where available), with every step through PyBullet's Python API, and with the numpy reference kernel.

Usage: ``.venv/bin/python benchmarks/bench_twin.py [--object cup] [--physics-hz 240] [--repeats 3]``.
Prints figures; the last line is JSON. Targets: tactile overhead (twin step - bare step) <= 1.5x
the bare step; the twin's real-time factor >= 0.6x bare stepping's. The run also measures the work
a twin must do beyond bare stepping whatever its kernel (each step: read the object's state from
PyBullet's Python API and apply the patch's wrench; each frame: draw the two fields' sensor noise)
and prints the real-time factor that work alone would leave: the ceiling of the second ratio for
steps through the Python API.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from twin.backend import ArmMotion, Command, GripperRequest, make_backend
from twin.objects import get_object
from twin.sim.world import SimWorld


def grasp_run(obj: str, physics_hz: float, kernel: str, direct: bool = True) -> dict[str, float]:
    """Reach (close by one POS count per frame until both pads exceed the object's threshold), squeeze
    two counts more, lift 10 cm and hold; a read() per 30 Hz frame, as the real loop."""
    be = make_backend("sim")
    be.configure({"object": obj, "physics_hz": physics_hz, "seed": 0, "tactile_kernel": kernel,
                  "direct_steps": direct})  # fmt: skip
    compiled_steps = be._direct is not None
    be.activate()
    spec = be.spec
    t0 = time.perf_counter()
    obs = be.read()
    pos = obs.gripper.POS
    while min(be.ground_truth().normal_force_n) <= spec.contact_threshold_n and obs.time_s < 10.0:
        pos += 1
        be.write(Command(gripper=GripperRequest(POS=pos, SPE=0, FOR=0)))
        obs = be.read()
    be.write(Command(gripper=GripperRequest(POS=pos + 2, SPE=0, FOR=0)))
    t_grasp = obs.time_s
    pose = list(obs.arm.tcp_pose)
    pose[2] += 0.10
    be.write(Command(arm=ArmMotion("moveL", tuple(pose), speed=0.25, acceleration=1.2)))
    while obs.time_s < t_grasp + 2.0:
        obs = be.read()
    wall = time.perf_counter() - t0
    gt = be.ground_truth()
    sim = obs.time_s
    # cost of one twin step while holding (contact active): best of 8 batches of 1/4 s, as the
    # machine may be shared
    n = max(1, int(physics_hz / 4))
    step_s = float("inf")
    for _ in range(8):
        t1 = time.perf_counter()
        be.step(n / physics_hz)
        step_s = min(step_s, (time.perf_counter() - t1) / n)
    held = be.ground_truth().held
    n_contact = len(be.patch.last.idx) if be.patch.last is not None else 0
    be.close()
    return dict(
        sim_s=sim,
        wall_s=wall,
        rtf=sim / wall,
        twin_step_us=step_s * 1e6,
        held=float(held and gt.held),
        contact_points=float(n_contact),
        compiled_steps=float(compiled_steps),
    )


def bare_run(obj: str, physics_hz: float, sim_s: float) -> dict[str, float]:
    """The same scene (table, UR5e, gripper, object), stepped by PyBullet alone."""
    w = SimWorld(get_object(obj), physics_hz=physics_hz)
    n = round(sim_s * physics_hz)
    t0 = time.perf_counter()
    for _ in range(n):
        w.step()
    wall = time.perf_counter() - t0
    m = max(1, int(physics_hz / 4))
    step_s = float("inf")
    for _ in range(8):
        t1 = time.perf_counter()
        for _ in range(m):
            w.step()
        step_s = min(step_s, (time.perf_counter() - t1) / m)
    w.close()
    return dict(bare_step_us=step_s * 1e6, bare_rtf=sim_s / wall)


def floor_run(obj: str, physics_hz: float) -> dict[str, float]:
    """The per-step PyBullet traffic (object state in, wrench out) and the per-frame noise draws."""
    w = SimWorld(get_object(obj), physics_hz=physics_hz)
    wrench = np.zeros(6)
    m = 2000
    io_s = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(m):
            st = w.object_state()
            w.apply_wrench(wrench, st.pos)
        io_s = min(io_s, (time.perf_counter() - t0) / m)
    w.close()
    rng = np.random.default_rng(0)
    field = np.zeros((400, 3))
    noise_s = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(200):
            for _ in range(2):  # per pad: forces and displacements
                _ = field + rng.normal(0.0, 0.002, size=field.shape)
                _ = field + rng.normal(0.0, 0.001, size=field.shape)
        noise_s = min(noise_s, (time.perf_counter() - t0) / 200)
    return dict(io_us=io_s * 1e6, noise_frame_us=noise_s * 1e6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="cup")
    ap.add_argument("--physics-hz", type=float, default=240.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    runs: dict[str, list[dict[str, float]]] = {"numba": [], "python_api": [], "numpy": []}
    bares = []
    for _ in range(args.repeats):  # interleaved: the machine is shared and its speed drifts
        for variant in runs:
            kernel = "numpy" if variant == "numpy" else "numba"
            runs[variant].append(grasp_run(args.object, args.physics_hz, kernel, direct=variant == "numba"))
        bares.append(bare_run(args.object, args.physics_hz, runs["numba"][-1]["sim_s"]))
    floor = floor_run(args.object, args.physics_hz)
    # best of the repeats: the machine is shared and noisy
    bare_us = min(b["bare_step_us"] for b in bares)
    bare_rtf = max(b["bare_rtf"] for b in bares)
    best = {k: (max(r["rtf"] for r in v), min(r["twin_step_us"] for r in v)) for k, v in runs.items()}
    rtf, twin_us = best["numba"]
    overhead = (twin_us - bare_us) / bare_us
    overhead_ref = (best["numpy"][1] - bare_us) / bare_us
    overhead_py = (best["python_api"][1] - bare_us) / bare_us
    rtf_py = best["python_api"][0]
    compiled_steps = bool(runs["numba"][0]["compiled_steps"])
    frame_steps = args.physics_hz / 30.0
    floor_step_us = floor["io_us"] + floor["noise_frame_us"] / frame_steps
    ceiling_ratio = bare_us / (bare_us + floor_step_us)
    r0 = runs["numba"][0]
    print(f"object {args.object}, physics {args.physics_hz:g} Hz, frames 30 Hz, best of {args.repeats}")
    print(f"grasp run: {r0['sim_s']:.2f} s simulated, held={bool(r0['held'])}, "
          f"{r0['contact_points']:.0f} contact points while holding")  # fmt: skip
    print(f"one physics step, bare PyBullet:                         {bare_us:8.1f} us")
    direct_note = "yes" if compiled_steps else "no (not available here)"
    print(f"steps between frames compiled through PyBullet's C API:  {direct_note}")
    print(f"one physics step while holding, twin:                    {twin_us:8.1f} us")
    print(f"one physics step, twin, all through the Python API:      {best['python_api'][1]:8.1f} us")
    print(f"one physics step, twin, numpy reference kernel:          {best['numpy'][1]:8.1f} us")
    print(f"tactile overhead (twin - bare) / bare:                   {overhead:8.2f} x (target <= 1.5)")
    print(f"tactile overhead, Python API steps:                      {overhead_py:8.2f} x")
    print(f"tactile overhead, numpy reference kernel:                {overhead_ref:8.2f} x")
    print(f"real-time factor, bare PyBullet stepping of the scene:   {bare_rtf:8.1f}")
    print(f"real-time factor, twin grasp (read per frame, IK, noise): {rtf:7.1f} = "
          f"{rtf / bare_rtf:.2f} x bare (target >= 0.6; Python API steps {rtf_py:.1f} = "
          f"{rtf_py / bare_rtf:.2f} x, numpy reference {best['numpy'][0]:.1f})")  # fmt: skip
    print(f"work beyond bare stepping through the Python API: {floor['io_us']:.1f} us/step of PyBullet state "
          f"and wrench, {floor['noise_frame_us']:.0f} us/frame of noise = {floor_step_us:.1f} us/step: "
          f"alone it caps that path's step-rate ratio at {ceiling_ratio:.2f} x bare")  # fmt: skip
    print(
        json.dumps(
            {
                "object": args.object,
                "physics_hz": args.physics_hz,
                "rtf": round(rtf, 2),
                "bare_rtf": round(bare_rtf, 2),
                "rtf_ratio": round(rtf / bare_rtf, 3),
                "rtf_ratio_ok": rtf / bare_rtf >= 0.6,
                "compiled_steps": compiled_steps,
                "rtf_python_api_steps": round(rtf_py, 2),
                "rtf_ratio_python_api_steps": round(rtf_py / bare_rtf, 3),
                "rtf_numpy_kernel": round(best["numpy"][0], 2),
                "twin_step_us": round(twin_us, 1),
                "twin_step_numpy_kernel_us": round(best["numpy"][1], 1),
                "bare_step_us": round(bare_us, 1),
                "overhead_x": round(overhead, 2),
                "overhead_ok": overhead <= 1.5,
                "overhead_python_api_steps_x": round(overhead_py, 2),
                "overhead_numpy_kernel_x": round(overhead_ref, 2),
                "floor_io_us_per_step": round(floor["io_us"], 2),
                "floor_noise_us_per_frame": round(floor["noise_frame_us"], 1),
                "step_rate_ceiling_ratio": round(ceiling_ratio, 3),
                "held": bool(r0["held"]),
                "rtf_all": [round(r["rtf"], 2) for r in runs["numba"]],
                "twin_step_us_all": [round(r["twin_step_us"], 1) for r in runs["numba"]],
            }
        )
    )


if __name__ == "__main__":
    main()
