"""Benchmark of the UR controller emulator on its wire, with the unmodified ur_rtde library as the client.

The emulators run as in ``python -m twin hil`` (the twin stepped in real time by the Tac3D stream, the UR
controller in a process of its own) and ur_rtde's receive interface streams every output at 500 Hz.
Measured in one run:

* the RTDE output rate seen by ur_rtde (its timestamps) and the controller cycles late by more than half a
  cycle (1 ms), first with the twin idle (the reference: the controller alone in its process), then with
  the twin stepping in real time;
* the round trip of a moveL: from the call (asynchronous) to the first TCP motion ur_rtde reads back,
  against the twin's frame period, which bounds it from below (the twin moves in 33 ms frames);
* 500 Hz command streams, servoJ then speedJ, from ur_rtde's control interface (``initPeriod`` /
  ``waitPeriod``, as its examples): the controller's late cycles while each stream runs, the stream's
  own rate, and how the joints followed (servoJ: the mean and largest lag behind the target; speedJ:
  the joint speed reached against the speed commanded).

Usage: ``.venv/bin/python benchmarks/bench_rtde.py [--seconds 10] [--moves 20]``. Prints figures; the last
line is JSON. Targets: rate 500 Hz with under 1 % late cycles while the twin runs in real time, the same
under the servoJ and speedJ streams.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from twin.emulators.hil import Emulators, start_emulators
from twin.emulators.ur_controller import pick_loopback_host


def stream(ems: Emulators, receive: object, seconds: float) -> dict[str, float]:
    """The output rate ur_rtde sees (distinct timestamps per wall second) and the controller's lateness."""
    assert ems.ur is not None
    ems.ur.call("reset_lateness")
    seen = set()
    t0 = time.monotonic()
    ts0 = receive.getTimestamp()  # type: ignore[attr-defined]
    while time.monotonic() - t0 < seconds:
        seen.add(receive.getTimestamp())  # type: ignore[attr-defined]
        time.sleep(0.0002)
    wall = time.monotonic() - t0
    ts1 = receive.getTimestamp()  # type: ignore[attr-defined]
    lat = ems.ur.call("health")["lateness"]
    return {
        "rate_hz": (ts1 - ts0) * 500.0 / wall,  # the controller's clock advances 2 ms per package
        "timestamps_seen_per_s": len(seen) / wall,
        "late_fraction": lat["late_fraction"],
        "lateness_p50_ms": lat["p50_ms"],
        "lateness_p99_ms": lat["p99_ms"],
        "cycles": lat["cycles"],
    }


def movel_round_trips(control: object, receive: object, n: int) -> list[float]:
    """Seconds from an asynchronous moveL call to the first TCP motion read back, ``n`` times (up and down
    1 cm in turn, waiting for each move to end)."""
    out = []
    for i in range(n):
        pose = list(receive.getActualTCPPose())  # type: ignore[attr-defined]
        target = list(pose)
        target[2] += 0.01 if i % 2 == 0 else -0.01
        t0 = time.perf_counter()
        control.moveL(target, 0.25, 1.2, True)  # type: ignore[attr-defined]
        while receive.getActualTCPPose() == pose and time.perf_counter() - t0 < 2.0:  # type: ignore[attr-defined]
            time.sleep(0.0002)
        out.append(time.perf_counter() - t0)
        while abs(receive.getActualTCPPose()[2] - target[2]) > 1e-6 and time.perf_counter() - t0 < 5.0:  # type: ignore[attr-defined]
            time.sleep(0.001)
        time.sleep(0.05)
    return out


def command_stream(ems: Emulators, control: object, receive: object, kind: str, seconds: float) -> dict:
    """``kind`` (servoJ or speedJ) at 500 Hz for ``seconds`` on joints 0 and 1 (a 0.5 Hz sine of 0.1 rad
    about the start for servoJ, of 0.1 rad/s for speedJ), then a stop and a moveJ back."""
    import math

    assert ems.ur is not None
    q0 = list(receive.getActualQ())  # type: ignore[attr-defined]
    ems.ur.call("reset_lateness")
    lags, sent, t0 = [], 0, time.monotonic()
    while (t := time.monotonic() - t0) < seconds:
        start = control.initPeriod()  # type: ignore[attr-defined]
        if kind == "servoJ":
            offset = 0.1 * math.sin(2 * math.pi * 0.5 * t)
            target = [q0[0] + offset, q0[1] + offset, *q0[2:]]
            control.servoJ(target, 0.5, 0.5, 0.002, 0.1, 300)  # type: ignore[attr-defined]
            lags.append(abs(target[0] - receive.getActualQ()[0]))  # type: ignore[attr-defined]
        else:
            qd = 0.1 * math.sin(2 * math.pi * 0.5 * t)
            control.speedJ([qd, -qd, 0, 0, 0, 0], 0.5, 0.002)  # type: ignore[attr-defined]
            lags.append(abs(qd - receive.getActualQd()[0]))  # type: ignore[attr-defined]
        sent += 1
        control.waitPeriod(start)  # type: ignore[attr-defined]
    wall = time.monotonic() - t0
    lat = ems.ur.call("health")["lateness"]
    (control.servoStop if kind == "servoJ" else control.speedStop)(10.0)  # type: ignore[attr-defined]
    control.moveJ(q0, 1.0, 1.4)  # type: ignore[attr-defined]
    steady = lags[len(lags) // 4 :]
    return {
        "commands_per_s": sent / wall,
        "late_fraction": lat["late_fraction"],
        "lateness_p99_ms": lat["p99_ms"],
        "cycles": lat["cycles"],
        "follow_error_mean": statistics.fmean(steady),
        "follow_error_max": max(steady),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each streaming window")
    ap.add_argument("--moves", type=int, default=20, help="moveL round trips to time")
    args = ap.parse_args()

    import rtde_control
    import rtde_receive

    host = pick_loopback_host()
    with start_emulators("cup_watering", arm_wire="rtde", ur_host=host, serve_tactile=False) as ems:
        receive = rtde_receive.RTDEReceiveInterface(host)
        control = rtde_control.RTDEControlInterface(host)
        try:
            idle = stream(ems, receive, args.seconds)
            ems.serve_tactile()  # from now on the twin steps in real time
            time.sleep(1.0)
            frames0 = ems.frames_served
            live = stream(ems, receive, args.seconds)
            twin_rtf = (ems.frames_served - frames0) / 30.0 / args.seconds
            trips = movel_round_trips(control, receive, args.moves)
            servoj = command_stream(ems, control, receive, "servoJ", args.seconds)
            speedj = command_stream(ems, control, receive, "speedJ", args.seconds)
        finally:
            control.disconnect()
            receive.disconnect()
    trips_ms = sorted(t * 1e3 for t in trips)
    frame_ms = 1e3 / 30.0
    p50 = statistics.median(trips_ms)
    p90 = trips_ms[min(len(trips_ms) - 1, int(0.9 * len(trips_ms)))]
    ok = (
        live["late_fraction"] < 0.01
        and abs(live["rate_hz"] - 500.0) < 5.0
        and servoj["late_fraction"] < 0.01
        and speedj["late_fraction"] < 0.01
    )
    print(
        f"RTDE rate, twin idle (reference):         {idle['rate_hz']:7.1f} Hz, "
        f"late {100 * idle['late_fraction']:.2f} % (p99 {idle['lateness_p99_ms']:.2f} ms)"
    )
    print(
        f"RTDE rate, twin in real time:             {live['rate_hz']:7.1f} Hz, "
        f"late {100 * live['late_fraction']:.2f} % (p99 {live['lateness_p99_ms']:.2f} ms)  (target < 1 %)"
    )
    print(f"twin real-time factor meanwhile:          {twin_rtf:7.2f}")
    print(
        f"moveL call -> first motion read back:     median {p50:.1f} ms, p90 {p90:.1f} ms "
        f"(twin frame period {frame_ms:.1f} ms; ratio {p50 / frame_ms:.2f})"
    )
    for name, r, unit in (("servoJ", servoj, "rad behind"), ("speedJ", speedj, "rad/s off")):
        print(
            f"{name} stream at {r['commands_per_s']:5.1f} Hz:          late {100 * r['late_fraction']:.2f} % "
            f"(p99 {r['lateness_p99_ms']:.2f} ms, target < 1 %); joint 0 {r['follow_error_mean']:.4f} {unit} "
            f"(mean), {r['follow_error_max']:.4f} (max)"
        )
    print(
        json.dumps(
            {
                "idle": idle,
                "servoJ": servoj,
                "speedJ": speedj,
                "live": live,
                "twin_rtf": round(twin_rtf, 3),
                "movel_first_motion_ms": {
                    "p50": round(p50, 2),
                    "p90": round(p90, 2),
                    "all": [round(t, 2) for t in trips_ms],
                },
                "frame_period_ms": round(frame_ms, 2),
                "movel_over_frame": round(p50 / frame_ms, 3),
                "rate_ratio_live_over_idle": round(live["rate_hz"] / idle["rate_hz"], 4),
                "ok": ok,
            }
        )
    )


if __name__ == "__main__":
    main()
