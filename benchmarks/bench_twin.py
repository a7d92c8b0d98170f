"""Benchmark of the PyBullet twin: cost of a twin step and the headless real-time factor of a grasp,
side by side with bare PyBullet stepping of the same scene (same bodies, same rate) in the same run.

Usage: ``.venv/bin/python benchmarks/bench_twin.py [--object cup] [--physics-hz 240] [--repeats 3]``.
Prints figures; the last line is JSON. Targets: real-time factor >= 20 in one process,
tactile overhead (twin step - bare step) <= 3x the bare step.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from twin.backend import ArmMotion, Command, GripperRequest, make_backend
from twin.objects import get_object
from twin.sim.world import SimWorld


def grasp_run(obj: str, physics_hz: float) -> dict[str, float]:
    """Reach (close by one POS count per frame until both pads exceed the object's threshold), squeeze
    two counts more, lift 10 cm and hold; a read() per 30 Hz frame, as the real loop."""
    be = make_backend("sim")
    be.configure({"object": obj, "physics_hz": physics_hz, "seed": 0})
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="cup")
    ap.add_argument("--physics-hz", type=float, default=240.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    runs, bares = [], []
    for _ in range(args.repeats):
        g = grasp_run(args.object, args.physics_hz)
        runs.append(g)
        bares.append(bare_run(args.object, args.physics_hz, g["sim_s"]))
    # best of the repeats: the machine is shared and noisy
    rtf = max(r["rtf"] for r in runs)
    twin_us = min(r["twin_step_us"] for r in runs)
    bare_us = min(b["bare_step_us"] for b in bares)
    bare_rtf = max(b["bare_rtf"] for b in bares)
    overhead = (twin_us - bare_us) / bare_us
    print(f"object {args.object}, physics {args.physics_hz:g} Hz, frames 30 Hz, best of {args.repeats}")
    print(
        f"grasp run: {runs[0]['sim_s']:.2f} s simulated, held={bool(runs[0]['held'])}, "
        f"{runs[0]['contact_points']:.0f} contact points while holding"
    )
    print(f"real-time factor, twin grasp (read per frame, IK, frames, noise): {rtf:8.1f}   (target >= 20)")
    print(f"real-time factor, bare PyBullet stepping of the same scene:       {bare_rtf:8.1f}")
    print(f"one physics step, twin (patch + implicit solve + pybullet):        {twin_us:8.1f} us")
    print(f"one physics step, bare PyBullet:                                   {bare_us:8.1f} us")
    print(
        f"tactile overhead (twin - bare) / bare:                             {overhead:8.2f} x (target <= 3)"
    )
    print(
        json.dumps(
            {
                "object": args.object,
                "physics_hz": args.physics_hz,
                "rtf": round(rtf, 2),
                "bare_rtf": round(bare_rtf, 2),
                "twin_step_us": round(twin_us, 1),
                "bare_step_us": round(bare_us, 1),
                "overhead_x": round(overhead, 2),
                "held": bool(runs[0]["held"]),
                "rtf_ok": rtf >= 20,
                "overhead_ok": overhead <= 3.0,
                "rtf_all": [round(r["rtf"], 2) for r in runs],
                "twin_step_us_all": [round(r["twin_step_us"], 1) for r in runs],
            }
        )
    )


if __name__ == "__main__":
    _ = np
    main()
