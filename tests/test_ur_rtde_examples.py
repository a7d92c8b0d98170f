"""ur_rtde's own Python examples (``examples/py/`` of the ur_rtde sdist whose wheel is installed, fetched
from PyPI at test time), run unmodified as subprocesses against the UR controller emulator in front of the
twin (`python -m twin emulators`), each from the twin's start pose. Each must end as it ends on a UR
controller, and the twin's arm, sampled here at 200 Hz, must do what the script commands: the synchronous
moves' targets within 0.5 mm and 0.001 rad, the asynchronous ones stopped short of theirs, the streams
tracked, the contact found, the refused commands refused. The examples connect to 127.0.0.1 (or
localhost), so the emulator serves there on the standard ports.

Two examples are not run: ``test_external_control.py`` drives a robot at 192.168.56.101 through the
ExternalControl URCap (the robot fetches the script from the client; there is no URCap to emulate), and
the others' coverage includes every command it sends.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import math
import signal
import subprocess
import sys
import tarfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rtde_control")

from twin.emulators.hil import Emulators, start_emulators
from twin.rig_geometry import pose_transform

NOT_RUN = {"test_external_control.py": "needs the ExternalControl URCap on a robot at 192.168.56.101"}
#: the examples that run until Ctrl-C, and for how long they run here [s]
INTERRUPTED = {
    "record_data_example.py": 3.0,
    "realtime_control_example.py": 3.0,
    "joint_pd_torque_control.py": 2.0,
}
JOINT_Q = [-1.54, -1.83, -2.28, -0.59, 1.60, 0.023]  # the examples' joint target


@pytest.fixture(scope="module")
def examples(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """examples/py of the installed ur_rtde's sdist."""
    version = importlib.metadata.version("ur_rtde")
    where = tmp_path_factory.mktemp("ur_rtde_sdist")
    subprocess.run(
        [sys.executable, "-m", "pip", "download", f"ur_rtde=={version}", "--no-binary", ":all:", "--no-deps",
         "-q", "-d", str(where)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    (sdist,) = where.glob("ur_rtde-*.tar.gz")
    with tarfile.open(sdist) as tar:
        members = [m for m in tar.getmembers() if "/examples/py/" in m.name and m.isfile()]
        tar.extractall(where, members=members, filter="data")
    (folder,) = where.glob("ur_rtde-*/examples/py")
    return folder


@pytest.fixture(scope="module")
def ems() -> Iterator[Emulators]:
    ems = start_emulators("pick_cup", arm_wire="rtde", ur_host="127.0.0.1")  # real time: the stream steps it
    try:
        yield ems
    finally:
        ems.close()


@dataclass
class Run:
    """One example's run: its exit code and output, and the twin's arm over it."""

    returncode: int
    stdout: str
    t: np.ndarray  # [s] since the start
    q: np.ndarray  # (n, 6) joint angles
    pose: np.ndarray  # (n, 6) TCP poses
    qd: np.ndarray  # (n, 6) joint speeds
    start_q: np.ndarray
    start_pose: np.ndarray
    not_emulated: dict[str, int]

    @property
    def end_q(self) -> np.ndarray:
        return self.q[-1]

    @property
    def end_pose(self) -> np.ndarray:
        return self.pose[-1]


def _as_a_users_process() -> None:
    """In the example's process before it starts: Ctrl-C delivered as a terminal delivers it (a test run
    in the background, or under nohup, ignores SIGINT, and its children would inherit that), and
    CAP_SYS_NICE dropped from its capabilities, so that it runs as an unprivileged user's does. Run as
    root, ``realtime_control_example.py`` would take SCHED_FIFO and spin in ur_rtde's ``waitPeriod``
    above the emulator, which a UR controller (a machine of its own) never shares two cores with."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    pr_capbset_drop, cap_sys_nice = 24, 23  # <linux/prctl.h>, <linux/capability.h>
    libc = ctypes.CDLL(None, use_errno=True)
    # EPERM: an unprivileged user, whom the scheduler refuses SCHED_FIFO anyway
    if libc.prctl(pr_capbset_drop, cap_sys_nice, 0, 0, 0) != 0 and ctypes.get_errno() != 1:
        raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP, CAP_SYS_NICE)")


def run_example(ems: Emulators, folder: Path, name: str, cwd: Path) -> Run:
    """Run ``name`` from the twin's start pose; the arm is sampled until the script ends and the arm rests."""
    ems.reset_world()
    arm = ems.arm_drive
    assert arm is not None and ems.ur is not None
    before = dict(ems.ur.health()["not_emulated"])
    samples: list[tuple[float, tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = []
    stop = threading.Event()
    t0 = time.monotonic()

    def sample() -> None:
        while not stop.is_set():
            s = arm.snapshot()
            samples.append((time.monotonic() - t0, s.q, s.tcp_pose, s.qd))
            time.sleep(0.005)

    start = arm.snapshot()
    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    proc = subprocess.Popen(
        [sys.executable, str(folder / name)],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=_as_a_users_process,
    )
    try:
        if name in INTERRUPTED:
            time.sleep(INTERRUPTED[name])
            proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{name} did not end; the controller's health: {ems.ur.health()}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    deadline = time.monotonic() + 10.0
    while arm.snapshot().moving and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.05)
    stop.set()
    sampler.join()
    after = ems.ur.health()["not_emulated"]
    refused = {k: v - before.get(k, 0) for k, v in after.items() if v - before.get(k, 0)}
    t, q, pose, qd = (np.array(x) for x in zip(*samples, strict=True))
    return Run(proc.returncode, out, t, q, pose, qd, np.array(start.q), np.array(start.tcp_pose), refused)


def _near_pose(a: np.ndarray, b: np.ndarray, mm: float = 0.5, rad: float = 0.001) -> bool:
    """Two TCP poses within ``mm`` and ``rad`` (the angle between their rotations)."""
    Ra, Rb = pose_transform(a)[:3, :3], pose_transform(b)[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (float(np.trace(Ra.T @ Rb)) - 1.0) / 2.0)))
    return float(np.linalg.norm(a[:3] - b[:3])) <= mm * 1e-3 and angle <= rad


def test_every_example_is_run_or_named_here(examples: Path) -> None:
    found = {p.name for p in examples.glob("*.py")}
    covered = {
        n.removeprefix("test_").removesuffix(".py") + ".py" for n in globals() if n.startswith("test_")
    }
    assert found - covered - set(NOT_RUN) == set(), "an example without a test here"


def test_move_async_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "move_async_example.py", tmp_path)
    assert r.returncode == 0, r.stdout
    # moveJ(+0.2 rad on the base) asynchronously, stopJ after 0.2 s: it moved, short of the target
    base = r.q[:, 0] - r.start_q[0]
    assert 0.01 < base.max() < 0.2
    # moveL(+0.1 m in z) asynchronously, stopL after 0.2 s: up, short of it
    rise = r.pose[:, 2] - r.start_pose[2]
    assert 0.005 < rise.max() < 0.1
    # then a synchronous moveJ back to the start
    assert np.max(np.abs(r.end_q - r.start_q)) <= 0.001 and _near_pose(r.end_pose, r.start_pose)


def test_move_path_async_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "move_path_async_example.py", tmp_path)
    assert r.returncode == 0, r.stdout
    assert "Async path started" in r.stdout and "Async path finished" in r.stdout
    assert r.stdout.count("Moving to path waypoint") >= 2  # the progress counted through the entries
    # the path's corners, each visited (within the 0.099 m blend) and the last one reached: twice
    corners = [(-0.140, -0.400, 0.300), (-0.140, -0.600, 0.300), (-0.140, -0.600, 0.100)]
    for c in corners:
        assert np.min(np.linalg.norm(r.pose[:, :3] - c, axis=1)) < 0.099
    end = np.array([-0.140, -0.400, 0.100, 0.0, 3.14, 0.0])
    assert _near_pose(r.end_pose, end)
    at_end = np.linalg.norm(r.pose[:, :3] - end[:3], axis=1) < 0.5e-3
    assert np.count_nonzero(np.diff(at_end.astype(int)) == 1) >= 2  # the sync run, then the async one


def test_movel_path_with_blend_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "movel_path_with_blend_example.py", tmp_path)
    assert r.returncode == 0, r.stdout
    assert np.min(np.linalg.norm(r.pose[:, :3] - (-0.143, -0.435, 0.20), axis=1)) < 0.5e-3  # blend 0
    assert np.min(np.linalg.norm(r.pose[:, :3] - (-0.143, -0.51, 0.21), axis=1)) < 0.02  # blend 0.02
    assert _near_pose(r.end_pose, np.array([-0.32, -0.61, 0.31, -0.001, 3.12, 0.04]))


def test_move_until_contact(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "move_until_contact.py", tmp_path)
    assert r.returncode == 0, r.stdout
    assert r.end_pose[2] < r.start_pose[2] - 0.01  # it went down, [0, 0, -0.1] m/s
    assert np.allclose(r.end_pose[[0, 1, 3, 4, 5]], r.start_pose[[0, 1, 3, 4, 5]], atol=1e-6)
    # and stopped with the fingertips on the table, within 0.5 mm
    gaps = ems.sim.tool_clearances_m()
    table = min(gaps[0], gaps[2])  # the fingers against the table
    assert abs(table) <= 0.5e-3, gaps


def test_servoj_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "servoj_example.py", tmp_path)
    assert r.returncode == 0, r.stdout
    # the synchronous moveJ reached JOINT_Q, then 2 s of servoJ added 1 rad to joints 0 and 1 (0.5 rad/s)
    reached = np.max(np.abs(r.q - JOINT_Q), axis=1) <= 0.001
    assert reached.any()
    want = np.array(JOINT_Q) + np.array([1.0, 1.0, 0, 0, 0, 0])
    # a lookahead of 0.1 s trails 0.05 rad at 0.5 rad/s; servoStop is a stopL, which the other joints
    # follow a little as the TCP decelerates along its path
    assert np.max(np.abs(r.end_q - want)) < 0.06


def test_speedj_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "speedj_example.py", tmp_path)
    assert r.returncode == 0, r.stdout
    reached = np.max(np.abs(r.q - JOINT_Q), axis=1) <= 0.001
    assert reached.any()
    # joint speeds ramped by 0.0005 rad/s a loop for 1000 loops to 0.5 rad/s, then speedStop: 2 s and
    # 0.5 rad on joints 0 and 1 at 500 Hz. On a loaded machine the example's loop runs slower than 500 Hz
    # and the ramp lasts longer (its step is per loop), so the distance grows; the top speed does not
    # (it trails the command by a few loops when the controller's cycles come late)
    moved = r.end_q - JOINT_Q
    assert 0.48 < moved[0] < 1.0 and abs(moved[1] - moved[0]) < 1e-3
    assert np.max(np.abs(moved[2:])) < 1e-3
    assert 0.45 < r.qd[np.argmax(reached) :, 0].max() <= 0.5 + 1e-9  # after the moveJ there


def test_forcemode_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "forcemode_example.py", tmp_path)
    assert r.returncode == 0, r.stdout
    assert np.max(np.abs(r.end_q - JOINT_Q)) <= 0.001  # the moveJ happened; force mode is refused
    assert r.not_emulated == {"FORCE_MODE": 1}


def test_io_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "io_example.py", tmp_path)
    assert r.returncode == 0, r.stdout
    lines = [ln for ln in r.stdout.splitlines() if "digital out" in ln]
    assert lines[-2:] == ["Standard digital out (7) is HIGH", "Tool digital out (16) is HIGH"], r.stdout


def test_record_data_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "record_data_example.py", tmp_path)
    assert r.returncode == 0 and "Data recording stopped" in r.stdout, r.stdout
    lines = (tmp_path / "robot_data.csv").read_text().splitlines()
    assert lines[0].startswith("timestamp,target_q_0")
    stamps = np.array([float(ln.split(",", 1)[0]) for ln in lines[1:]])
    # about 3 s at 500 Hz: ur_rtde's recorder writes the latest package on a 500 Hz clock of its own (the
    # same package twice when the next is late), the controller sends one per 2 ms cycle
    assert 500 * 1 < len(stamps) < 500 * 4 and 2.0 < stamps[-1] - stamps[0] < 3.5
    steps = np.diff(stamps) / 0.002
    assert np.allclose(steps, np.round(steps), atol=1e-3) and np.all(np.round(steps) >= 0)
    assert np.median(steps) == pytest.approx(1.0)


def test_realtime_control_example(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "realtime_control_example.py", tmp_path)
    assert r.returncode == 0 and "Control Interrupted!" in r.stdout, r.stdout
    # a servoL circle of radius 0.075 m about the start at 1 Hz: the TCP keeps to it once on it
    centre = r.start_pose[:2]
    radius = np.linalg.norm(r.pose[:, :2] - centre, axis=1)
    on = r.t > r.t[np.argmax(radius > 0.07)] + 1.0
    assert on.sum() > 100 and np.all(np.abs(radius[on] - 0.075) < 0.01)


def test_joint_pd_torque_control(ems: Emulators, examples: Path, tmp_path: Path) -> None:
    r = run_example(ems, examples, "joint_pd_torque_control.py", tmp_path)
    # it loops until Ctrl-C and has no handler for it (on a robot too); direct torque is refused
    assert "KeyboardInterrupt" in r.stdout and r.returncode != 0
    assert r.not_emulated == {"DIRECT_TORQUE": 1}
    assert np.max(np.abs(r.q - r.start_q)) < 1e-9  # the arm never moved


def test_rtde_joint_and_tcp_outputs_agree(ems: Emulators) -> None:
    """What ur_rtde's receive interface reads: the TCP pose is the forward kinematics of the joint angles
    in the same package, at rest and during a moveJ."""
    import rtde_control
    import rtde_receive

    from twin.rig_geometry import tcp_transform

    ems.reset_world()
    receive = rtde_receive.RTDEReceiveInterface("127.0.0.1")
    control = rtde_control.RTDEControlInterface("127.0.0.1")
    try:
        q0 = receive.getActualQ()
        target = [q0[0] + 0.3, *q0[1:]]
        assert control.moveJ(target, 0.5, 1.0, True)
        moving = 0
        for _ in range(100):
            r = receive
            got = r.getActualQ(), r.getTargetQ(), r.getActualTCPPose(), r.getActualQd()
            if got[0] != r.getActualQ():
                continue  # a new package came in between the reads
            q, q_target, pose, qd = got
            assert q == q_target
            np.testing.assert_allclose(pose_transform(pose), tcp_transform(q), atol=1e-9)
            moving += any(abs(v) > 0.01 for v in qd)
            time.sleep(0.01)
        assert moving > 10  # the joint speeds are reported while it moves
        control.stopScript()
    finally:
        control.disconnect()
        receive.disconnect()
