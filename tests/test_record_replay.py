"""Recording to MCAP, replaying through the runner, plotting, and durability.

One short twin run is recorded once per module (3 s of cup_watering) and reused."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from twin.backend import Command, GripperRequest, LifecycleState, make_backend
from twin.errors import BackendStateError, TwinConfigError, TwinError
from twin.estimators import RECOMMENDED_STACK
from twin.recording import (
    SCHEMAS,
    Recorder,
    RecordingError,
    decode_array,
    encode_array,
    read_recording,
)
from twin.recording.foxglove import FIELD_TOPICS, ROBOT_DESCRIPTIONS
from twin.recording.foxglove import TOPIC_SCHEMAS as FOXGLOVE_TOPICS
from twin.replay import ReplayBackend, compare_replay, recorded_ticks
from twin.runner import Runner
from twin.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "cup_watering"
DURATION_S = 3.0
EXPECTED_TOPICS = {
    "/tactile/left", "/tactile/right", "/gripper/state", "/arm/state", "/contact", "/estimate",
    "/command", "/controller", "/ground_truth",
}  # fmt: skip


def _sim(scenario, seed):
    from twin.scenario import backend_config

    b = make_backend("sim")
    b.configure(backend_config(scenario, seed=seed, headless=True))
    return b


def _meta(scenario, seed):
    # the stack the Runner runs by default: the recommended one
    est, ctl = RECOMMENDED_STACK
    return {"scenario": scenario.name, "scenario_arg": SCENARIO, "seed": seed, "estimator": est,
            "controller": ctl, "duration_s": DURATION_S, "control_hz": scenario.control_hz}  # fmt: skip


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """(path, RunResult, the observations the runner saw) of a 3 s twin run, recorded."""
    scenario = load_scenario(SCENARIO)
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    seen = []
    b = _sim(scenario, 0)
    with Recorder(path, metadata=_meta(scenario, 0), chunk_size=256 << 10) as rec:
        runner = Runner(
            b, scenario, seed=0, duration_s=DURATION_S, sinks=[rec, lambda s: seen.append(s.observation)]
        )
        result = runner.run()
        rec.add_metadata("summary", result.summary)
    b.close()
    assert rec.errors == 0 and rec.ticks_written == len(result.rows) == len(seen)
    return path, result, seen


# -- the file ----------------------------------------------------------------------------------------------
def test_file_opens_with_the_mcap_reader_and_lists_channels_and_schemas(recorded):
    from mcap.reader import make_reader

    path, result, _ = recorded
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        # and Foxglove's views: its types and the URDFs (also attached to the file)
        assert set(topics) == EXPECTED_TOPICS | set(FOXGLOVE_TOPICS) | set(ROBOT_DESCRIPTIONS)
        assert {a.name for a in reader.iter_attachments()} == set(ROBOT_DESCRIPTIONS.values())
        binary = {"/tactile/left", "/tactile/right", *FIELD_TOPICS}
        for topic, ch in topics.items():
            schema = summary.schemas[ch.schema_id]
            title = (FOXGLOVE_TOPICS[topic] if topic in FOXGLOVE_TOPICS
                     else "std_msgs/String" if topic in ROBOT_DESCRIPTIONS else SCHEMAS[topic]["title"])
            assert schema.name == title
            if topic in binary:  # protobuf, with the schema a viewer decodes it by
                assert ch.message_encoding == schema.encoding == "protobuf"
            else:
                assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
                assert json.loads(schema.data)["title"] == title
        n = len(result.rows)
        counts = summary.statistics.channel_message_counts
        assert counts[topics["/controller"].id] == n
        assert counts[topics["/tactile/left"].id] == n
        assert summary.statistics.chunk_count >= 2
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metadata["run"]["scenario"] == SCENARIO and json.loads(metadata["run"]["seed"]) == 0
        assert "mu_hat_final" in metadata["summary"]
        last_t = -1
        for _schema, channel, message in reader.iter_messages(topics=["/controller"]):
            body = json.loads(message.data)
            assert message.log_time == round(body["time_s"] * 1e9) >= last_t
            assert set(SCHEMAS[channel.topic]["required"]) <= set(body)
            last_t = message.log_time


def test_recorded_messages_hold_the_schemas_required_fields(recorded):
    rec = read_recording(recorded[0])
    assert rec.complete and rec.error is None
    for topic, msgs in rec.messages.items():
        required = set(SCHEMAS[topic]["required"])
        for m in msgs:
            assert required <= set(m), (topic, required - set(m))
    est = rec.topic("/estimate")[-1]
    assert len(est["bin_edges"]) == len(est["histogram"]) + 1
    assert abs(sum(est["histogram"]) - 1.0) < 1e-9


def test_tactile_frames_are_replayed_bit_exact(recorded):
    path, _, seen = recorded
    ticks = recorded_ticks(read_recording(path))
    assert len(ticks) == len(seen)
    for tick, obs in zip(ticks, seen, strict=True):
        got = tick["observation"]
        assert got.time_s == obs.time_s and got.gripper == obs.gripper and got.arm == obs.arm
        assert got.tactile_fresh == obs.tactile_fresh
        for f_got, f_obs in zip(got.tactile, obs.tactile, strict=True):
            assert list(f_got) == list(f_obs)
            for k, v in f_obs.items():
                if isinstance(v, np.ndarray):
                    assert f_got[k].dtype == v.dtype and f_got[k].shape == v.shape
                    assert f_got[k].tobytes() == v.tobytes(), k
                else:
                    assert f_got[k] == v, k


def test_array_encoding_round_trips_any_byte_order_and_layout():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(400, 3))
    for x in (a, a.T, a.astype(">f8"), a[::2], np.array([[np.nan, np.inf, -0.0]])):
        y = decode_array(json.loads(json.dumps(encode_array(x))))
        assert y.shape == x.shape
        assert np.array_equal(y, x, equal_nan=True) and np.signbit(y).tolist() == np.signbit(x).tolist()


# -- replay ------------------------------------------------------------------------------------------------
def test_replay_with_the_same_seed_gives_the_same_estimates(recorded):
    path, result, _ = recorded
    scenario = load_scenario(SCENARIO)
    b = make_backend("replay")
    b.configure({"path": str(path)})
    n = b.n_ticks
    replay = Runner(b, scenario, seed=0, duration_s=(n - 0.5) / scenario.control_hz).run()
    assert len(replay.rows) == len(result.rows) == n
    for r0, r1 in zip(result.rows, replay.rows, strict=True):
        assert r1["phase"] == r0["phase"]
        assert r1["mu_hat"] == r0["mu_hat"] or (np.isnan(r1["mu_hat"]) and np.isnan(r0["mu_hat"]))
        assert r1["pos_cmd"] == r0["pos_cmd"]
    cmp = compare_replay(replay.rows, path)
    assert cmp["ticks_compared"] > 0 and cmp["mu_hat_abs_diff_max"] == 0.0
    assert cmp["mu_hat_exact_ticks"] == cmp["ticks_compared"] and cmp["phase_agreement"] == 1.0
    # the ground truth came back too, so the replay is scored like the run
    for k in ("held", "max_slip_mm", "mu_true_final", "mu_abs_err_median"):
        assert replay.summary[k] == result.summary[k], k
    # commands were computed and logged, not executed
    assert len(b.commands) == n and all(isinstance(c, Command) for c in b.commands)


def test_replay_with_another_seed_differs_and_compare_says_so(recorded):
    path, _, _ = recorded
    scenario = load_scenario(SCENARIO)
    b = make_backend("replay")
    b.configure({"path": str(path)})
    rows = Runner(b, scenario, seed=123, duration_s=(b.n_ticks - 0.5) / scenario.control_hz).run().rows
    cmp = compare_replay(rows, path)
    assert cmp["mu_hat_abs_diff_max"] > 0.0


def test_replay_backend_after_the_end_and_contract(recorded):
    path, _, seen = recorded
    b = ReplayBackend()
    with pytest.raises(TwinConfigError, match="path"):
        b.configure({})
    with pytest.raises(TwinConfigError, match="unknown replay config"):
        b.configure({"path": str(path), "speed": 2})
    b.configure({"path": str(path)})
    with pytest.raises(BackendStateError):
        b.write(Command(GripperRequest(0, 0, 0)))
    b.activate()
    obs = [b.read() for _ in range(len(seen))]
    assert obs[-1].time_s == seen[-1].time_s
    truth = b.ground_truth()
    assert isinstance(truth, dict) and "mu" in truth
    after = [b.read() for _ in range(3)]
    period = b.period_s
    for i, o in enumerate(after, 1):
        assert o.tactile_fresh == (False, False)
        assert o.tactile[0]["index"] == seen[-1].tactile[0]["index"]
        assert o.time_s == pytest.approx(seen[-1].time_s + i * period)
    assert b.finished and b.ground_truth() is None
    b.write(Command(GripperRequest(10, 20, 30)))
    assert b.commands[-1].gripper == GripperRequest(10, 20, 30)
    assert len(b.recorded_estimates) == len(seen)
    b.close()
    assert b.state is LifecycleState.FINALIZED


def test_replay_loop_starts_over_with_the_clock_running_on(recorded):
    path, _, seen = recorded
    b = make_backend("replay")
    b.configure({"path": str(path), "loop": True})
    b.activate()
    n = b.n_ticks
    obs = [b.read() for _ in range(n + 2)]
    assert obs[n].tactile[0]["3D_Forces"].tobytes() == seen[0].tactile[0]["3D_Forces"].tobytes()
    assert obs[n].time_s > obs[n - 1].time_s and not b.finished


def test_cli_replay_and_plot(recorded, tmp_path, capsys):
    from twin.cli import main

    path, _, _ = recorded
    out = tmp_path / "replay.json"
    assert main(["replay", str(path), "--summary", str(out), "-q"]) == 0
    summary = json.loads(out.read_text())
    assert summary["backend"] == "replay" and summary["replay"]["mu_hat_abs_diff_max"] == 0.0
    png = tmp_path / "fig.png"
    assert main(["plot", str(path), "--out", str(png)]) == 0
    for p in (png, tmp_path / "fig_cf.png"):
        assert p.stat().st_size > 10_000 and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- durability and errors ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "bad",
    [lambda tmp: tmp / "missing" / "x.mcap", lambda tmp: Path("/proc/x.mcap"), lambda tmp: tmp],
    ids=["no-such-dir", "proc", "a-directory"],
)
def test_unwritable_path_is_a_clear_error_at_construction(tmp_path, bad):
    with pytest.raises(RecordingError, match="cannot record to"):
        Recorder(bad(tmp_path))


def test_too_little_free_space_is_an_error_at_construction(tmp_path):
    with pytest.raises(RecordingError, match="MiB free"):
        Recorder(tmp_path / "x.mcap", min_free_bytes=1 << 62)
    assert not (tmp_path / "x.mcap").exists()


def test_a_full_device_fails_the_test_write():
    with pytest.raises(RecordingError, match="cannot record to /dev/full"):
        Recorder("/dev/full", min_free_bytes=0)


def test_cli_unwritable_record_path_exits_2_before_the_run(tmp_path, capsys):
    from twin.cli import main

    t0 = time.monotonic()
    (tmp_path / "a_file").write_text("")  # a folder that cannot be made: its parent is a file
    assert main(["run", "--scenario", SCENARIO, "--record", str(tmp_path / "a_file" / "x.mcap")]) == 2
    err = capsys.readouterr().err
    assert "argument --record" in err and "not a writable folder" in err and len(err.splitlines()) == 1
    assert time.monotonic() - t0 < 5.0
    # a missing folder is made before the run
    assert main(["run", "--scenario", SCENARIO, "--duration", "0.1", "-q", "--record",
                 str(tmp_path / "new" / "x.mcap")]) == 0  # fmt: skip
    assert (tmp_path / "new" / "x.mcap").stat().st_size > 0


class _FillsUp:
    """A file that takes ``limit`` bytes and then fails every write with ENOSPC."""

    def __init__(self, path: Path, limit: int) -> None:
        self._fh = open(path, "wb")
        self.limit = limit

    def write(self, b) -> int:
        if self._fh.tell() + len(b) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._fh.write(b)

    def tell(self) -> int:
        return self._fh.tell()

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def test_disk_full_mid_run_stops_recording_and_not_the_loop(tmp_path, monkeypatch):
    import twin.recording.writer as recorder_mod

    path = tmp_path / "full.mcap"
    monkeypatch.setattr(recorder_mod, "_open_output", lambda p: _FillsUp(p, 256 << 10))
    scenario = load_scenario(SCENARIO)
    b = _sim(scenario, 0)
    rec = Recorder(path, metadata=_meta(scenario, 0), chunk_size=256 << 10)
    result = Runner(b, scenario, seed=0, duration_s=DURATION_S, sinks=[rec]).run()
    rec.close()
    b.close()
    assert len(result.rows) == int(np.ceil(DURATION_S * scenario.control_hz))
    assert result.summary["counters"]["sink_errors"] == 0
    assert rec.stopped and rec.errors >= 1 and isinstance(rec.error, OSError)
    assert 0 < rec.ticks_written < len(result.rows)
    back = read_recording(path)  # what reached the disk before it filled up is readable
    assert not back.complete and 0 < back.n_ticks <= rec.ticks_written


def test_a_truncated_file_reads_up_to_its_last_complete_chunk(recorded, tmp_path):
    path, result, _ = recorded
    data = path.read_bytes()
    full = read_recording(path)
    for frac in (0.25, 0.5, 0.9, 0.999):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        rec = read_recording(cut)
        assert not rec.complete
        ticks = [m["tick"] for m in rec.topic("/controller")]
        assert ticks == list(range(len(ticks))) and 0 < len(ticks) <= len(result.rows)
        for topic in ("/tactile/left", "/tactile/right", "/gripper/state", "/arm/state", "/command"):
            assert [m["tick"] for m in rec.topic(topic)] == ticks, topic  # whole ticks only
        assert rec.topic("/controller") == full.topic("/controller")[: len(ticks)]
    with pytest.raises(RecordingError, match="not a readable MCAP"):
        (tmp_path / "junk.mcap").write_bytes(b"not mcap at all")
        read_recording(tmp_path / "junk.mcap")


def test_killed_recording_process_leaves_a_readable_file(tmp_path):
    """Record in real time in a subprocess, SIGKILL it mid-run, read the file back."""
    path = tmp_path / "killed.mcap"
    cmd = [sys.executable, "-m", "twin", "run", "--scenario", SCENARIO, "--realtime", "--headless", "-q",
           "--record", str(path)]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:  # wait for a few chunks (about 2 s of run time)
            if path.exists() and path.stat().st_size > 3 << 20:
                break
            if proc.poll() is not None:
                pytest.fail(f"recording process ended early: {proc.stderr.read().decode()}")
            time.sleep(0.1)
        else:
            pytest.fail("the recording did not grow")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    rec = read_recording(path)
    assert not rec.complete
    assert rec.run["scenario"] == SCENARIO
    ticks = [m["tick"] for m in rec.topic("/controller")]
    assert len(ticks) >= 20 and ticks == list(range(len(ticks)))
    for topic in ("/tactile/left", "/tactile/right", "/gripper/state", "/arm/state", "/ground_truth"):
        assert [m["tick"] for m in rec.topic(topic)] == ticks, topic
    observations = recorded_ticks(rec)
    assert len(observations) == len(ticks)
    f = observations[-1]["observation"].tactile[0]
    assert f["3D_Forces"].shape == (400, 3) and f["3D_Forces"].dtype == np.float64
    assert np.isfinite(f["3D_Forces"]).all()
    # and it replays
    b = make_backend("replay")
    b.configure({"path": str(path)})
    scenario = load_scenario(SCENARIO)
    rows = (
        Runner(b, scenario, seed=scenario.seed, duration_s=(b.n_ticks - 0.5) / scenario.control_hz).run().rows
    )
    assert compare_replay(rows, rec)["mu_hat_abs_diff_max"] in (0.0, None)


def test_recording_errors_are_twin_errors():
    assert issubclass(RecordingError, TwinError)


def test_recorder_replay_and_plot_import_no_simulator():
    code = (
        "import sys, twin.recording, twin.replay, twin.plot\n"
        "leaked = [m for m in ('pybullet', 'viser', 'twin.sim', 'twin.runner') if m in sys.modules]\n"
        "assert not leaked, leaked\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_cli_run_record_writes_metadata_and_summary(tmp_path, capsys):
    from twin.cli import main

    path = tmp_path / "cli.mcap"
    assert main(["run", "--scenario", SCENARIO, "--duration", "1", "--seed", "4", "--record", str(path)]) == 0
    assert f"to {path}" in capsys.readouterr().err  # the note goes to stderr, stdout is the summary
    rec = read_recording(path)
    assert rec.complete and rec.n_ticks == 30
    assert rec.run["scenario_arg"] == SCENARIO and rec.run["seed"] == 4 and rec.run["duration_s"] == 1.0
    assert json.loads(rec.metadata["summary"]["seed"]) == 4


def test_every_message_validates_against_its_declared_schema(recorded):
    jsonschema = pytest.importorskip("jsonschema")
    rec = read_recording(recorded[0])
    for topic, msgs in rec.messages.items():
        validator = jsonschema.Draft202012Validator(SCHEMAS[topic])
        for m in msgs[:: max(1, len(msgs) // 20)]:
            if topic.startswith("/tactile/"):  # protobuf in the file: as the JSON encoding holds it
                m = {**m, "arrays": {k: encode_array(v) for k, v in m["arrays"].items()}}
            validator.validate(m)


def test_the_arm_request_is_recorded_when_the_snapshot_carries_the_command(recorded, tmp_path):
    """The runner's Snapshot has no Command yet; the recorder writes its arm part once it does."""
    from twin.backend import ArmMotion

    scenario = load_scenario(SCENARIO)
    snaps = []
    b = _sim(scenario, 0)
    Runner(b, scenario, seed=0, duration_s=0.2, sinks=[snaps.append]).run()
    b.close()

    class WithCommand:
        def __init__(self, snap, command):
            self._snap, self.command = snap, command

        def __getattr__(self, name):
            return getattr(self._snap, name)

    arm = ArmMotion("moveL", (0.1, 0.2, 0.3, 3.14, 0.0, 0.0), speed=0.05)
    path = tmp_path / "arm.mcap"
    with Recorder(path) as rec:
        for s in snaps:
            rec(WithCommand(s, Command(GripperRequest(1, 2, 3), arm)))
    cmd = read_recording(path).topic("/command")[0]
    assert cmd["arm"]["kind"] == "moveL" and cmd["arm"]["target"] == list(arm.target)
    assert cmd["arm"]["speed"] == 0.05


def test_dataclass_channels_record_exactly_their_declared_fields(recorded):
    """Schema and message of a dataclass channel come from one declaration: every recorded message
    carries the schema's properties and no others, and a field added to a dataclass appears in
    both (a drift between the two cannot be written)."""
    from dataclasses import make_dataclass

    from twin.recording.schema import DATACLASS_TOPICS, DataclassTopic, dataclass_message, dataclass_schema

    rec = read_recording(recorded[0])
    common = {"tick", "time_s", "wall_s"}
    for topic, decl in DATACLASS_TOPICS.items():
        props = set(SCHEMAS[topic]["properties"]) - common
        assert props == {decl.key(n) for n in decl.names()} | set(decl.extra), topic
        for m in rec.topic(topic)[:3]:
            assert set(m) - common == props, topic
    Grown = make_dataclass("Grown", [("a", float), ("b", "tuple[int, int]"), ("c", "str | None", None)])
    decl = DataclassTopic(Grown, "t.Grown", "a dataclass with one field more")
    schema = dataclass_schema(decl)
    assert {"a", "b", "c"} <= set(schema["properties"]) and schema["properties"]["b"]["maxItems"] == 2
    assert set(schema["required"]) == {"tick", "time_s", "a", "b"}
    assert dataclass_message(decl, Grown(1.0, (2, 3))) == {"a": 1.0, "b": [2, 3], "c": None}
    assert "sim_time_s" in SCHEMAS["/ground_truth"]["required"]  # GroundTruth.time_s, kept apart
    assert rec.topic("/ground_truth")[5]["sim_time_s"] > 0.0
    with pytest.raises(KeyError, match="undeclared"):
        dataclass_message(decl, Grown(1.0, (2, 3)), extra_value=1)


def test_hardware_recordings_log_in_epoch_time_and_keep_run_time_in_the_messages(tmp_path):
    """The rig and hil record with epoch log times (lined up with the lab's other logs); the twin with
    run time. Both keep run time in every message's time_s."""
    import time as _time

    from mcap.reader import make_reader

    from twin.recording import Recorder

    scenario = load_scenario(SCENARIO)
    for epoch in (False, True):
        path = tmp_path / f"epoch{epoch}.mcap"
        b = _sim(scenario, 0)
        t0 = _time.time()
        with Recorder(path, epoch_log_time=epoch) as rec:
            Runner(b, scenario, seed=0, duration_s=0.5, sinks=[rec]).run()
        b.close()
        with open(path, "rb") as f:
            reader = make_reader(f)
            meta = {m.name: m.metadata for m in reader.iter_metadata()}["run"]
            found = reader.iter_messages(topics=["/controller"])
            msgs = [(m.log_time, json.loads(m.data)) for _, _, m in found]
        assert meta["log_time"] == ("epoch" if epoch else "run")
        log_s = msgs[-1][0] / 1e9
        assert msgs[-1][1]["time_s"] == pytest.approx(0.5, abs=0.05)
        if epoch:
            assert t0 - 1.0 < log_s < _time.time() + 1.0
        else:
            assert log_s == pytest.approx(msgs[-1][1]["time_s"], abs=1e-6)


def test_recording_frame_keeps_every_field(recorded):
    """The DataFrame of a topic has the strings, lists and nested fields the messages carry."""
    from twin.api import recording_frame

    path, result, _ = recorded
    ctl = recording_frame(path, "/controller")
    assert len(ctl) == len(result.rows)
    assert list(ctl["phase"]) == [r["phase"] for r in result.rows]
    assert any(len(e) for e in ctl["events"]) and all(isinstance(e, list) for e in ctl["events"])
    cmd = recording_frame(path, "/command")
    assert {"gripper_POS", "gripper_SPE", "gripper_FOR"} <= set(cmd.columns)
    assert cmd["gripper_POS"].dropna().between(0, 255).all() and cmd["gripper_POS"].nunique() > 1
    contact = recording_frame(path, "/contact")
    assert {"sensors_0_normal_force_n", "sensors_1_normal_force_n"} <= set(contact.columns)
