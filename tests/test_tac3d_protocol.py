"""Tac3D wire format: encode / reassemble round trips, fragment sizes, rejection of bad input, and the
built-in UDP receiver against the emulator on 127.0.0.1."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest
import yaml

from twin.emulators.tac3d_emulator import ZEROED_FIELDS, LinkImpairment, Tac3DEmulator, synthetic_tac3d_frame
from twin.errors import SensorTimeoutError
from twin.real.errors import Tac3DEncodeError, Tac3DSdkUnavailableError, Tac3DUnknownSensorError
from twin.real.tac3d_protocol import (
    REJECTION_REASONS,
    TAC3D_CHUNK_BYTES,
    TAC3D_DATAGRAM_HEADER,
    TAC3D_MAX_DATAGRAM_BYTES,
    TAC3D_REQUIRED_FIELDS,
    Tac3DCounters,
    Tac3DReassembler,
    encode_tac3d_frame,
    parse_datagram_header,
)
from twin.real.tac3d_receiver import Tac3DReceiver, VendorTac3DReceiver, make_tac3d_source

SN = "AD2-0065L"


@pytest.fixture(autouse=True)
def no_leaked_threads():
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 2.0
    while (left := [t for t in set(threading.enumerate()) - before if t.is_alive()]) and \
            time.monotonic() < deadline:
        time.sleep(0.01)
    assert not left, f"threads left running: {left}"


def random_frame(rng: np.random.Generator, *, sn: str = SN, index: int = 1811, n_points: int = 400) -> dict:
    """Arrays with awkward bit patterns (negative zero, subnormals, huge and tiny values)."""
    frame: dict = {"SN": sn, "index": index, "timestamp": 68.016885}
    for name in TAC3D_REQUIRED_FIELDS:
        rows = 1 if "Resultant" in name else n_points
        a = rng.normal(size=(rows, 3)) * 10.0 ** rng.integers(-300, 300, size=(rows, 3))
        a.flat[0] = -0.0
        if a.size > 2:
            a.flat[1] = 5e-324
            a.flat[2] = np.finfo(np.float64).max
        frame[name] = a
    return frame


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def assert_bit_exact(got: dict, want: dict) -> None:
    for name in TAC3D_REQUIRED_FIELDS:
        assert got[name].dtype == np.float64
        assert got[name].shape == np.shape(want[name]), name
        np.testing.assert_array_equal(bits(got[name]), bits(want[name]), err_msg=name)


def only(counters: Tac3DCounters, reason: str, count: int = 1) -> None:
    assert getattr(counters, reason) == count, counters
    others = {r: getattr(counters, r) for r in REJECTION_REASONS if r != reason and getattr(counters, r)}
    assert not others, f"unexpected rejections {others}"


# ------------------------------------------------------------------------------------------ encode / decode


def test_round_trip_is_bit_exact_in_any_datagram_order() -> None:
    rng = np.random.default_rng(1)
    frame = random_frame(rng)
    datagrams = encode_tac3d_frame(frame, serial=123456)
    for order in (list(range(len(datagrams))), list(reversed(range(len(datagrams)))),
                  list(rng.permutation(len(datagrams)))):
        r = Tac3DReassembler(start_time_s=0.0)
        outs = [r.feed(datagrams[i], ("127.0.0.1", 1), 10.0) for i in order]
        assert all(o is None for o in outs[:-1])
        got = outs[-1]
        assert got is not None
        assert list(got)[:5] == ["index", "SN", "sendTimestamp", "recvTimestamp", "message"]
        assert (got["SN"], got["index"], got["sendTimestamp"], got["recvTimestamp"], got["message"]) == (
            SN, 1811, 68.016885, 10.0, "")
        assert_bit_exact(got, frame)
        assert not got["3D_Forces"].flags.writeable  # read-only like the SDK's np.frombuffer views
        assert r.counters.frames == 1 and r.counters.rejected == 0 and r.pending_frames == 0


def test_fragment_sizes_and_chunk_placement() -> None:
    frame = random_frame(np.random.default_rng(2))
    frame["InitializeProgress"] = 100.0
    datagrams = encode_tac3d_frame(frame, serial=7)
    payload = b"".join(np.ascontiguousarray(frame[k]).tobytes() for k in TAC3D_REQUIRED_FIELDS)
    payload += struct.pack("<d", 100.0)
    n_data = -(-len(payload) // TAC3D_CHUNK_BYTES)
    assert len(datagrams) == n_data + 1 == 29
    assert all(len(d) <= TAC3D_MAX_DATAGRAM_BYTES for d in datagrams)
    for k, d in enumerate(datagrams):
        assert parse_datagram_header(d) == (7, n_data, k)
        if 1 <= k < n_data:
            assert len(d) == 8 + TAC3D_CHUNK_BYTES == 1400
        if k >= 1:  # the vendor C++ receiver places chunk k at (k-1)*1392
            assert d[8:] == payload[(k - 1) * TAC3D_CHUNK_BYTES:k * TAC3D_CHUNK_BYTES]
    assert 0 < len(datagrams[-1]) - 8 <= TAC3D_CHUNK_BYTES


def test_header_is_ascii_yaml_with_quoted_sn_and_exact_floats() -> None:
    frame = random_frame(np.random.default_rng(3), sn="0001")
    for stamp in (68.016885, 1e-05, 1e16, 0.1, 0.0, 123456.789012345678):
        frame["timestamp"] = stamp
        head_bytes = encode_tac3d_frame(frame, serial=1)[0][8:]
        text = head_bytes.decode("ascii")
        loaders = [lambda t: yaml.safe_load(t)]
        try:  # the SDK parses with ruamel.yaml (YAML 1.2); PyYAML is YAML 1.1
            import ruamel.yaml

            loaders.append(lambda t: ruamel.yaml.YAML().load(t))
        except ImportError:
            pass
        for load in loaders:
            head = load(text)
            assert head["SN"] == "0001" and head["index"] == 1811 and head["msg"] == ""
            assert isinstance(head["timestamp"], float) and head["timestamp"] == stamp
            items = {item["name"]: item for item in head["data"]}
            assert list(items) == list(TAC3D_REQUIRED_FIELDS)
            assert items["3D_Forces"] == {"name": "3D_Forces", "type": "mat", "dtype": "f64", "width": 3,
                                          "height": 400, "offset": 28800, "length": 9600}


def test_extra_fields_and_initialize_progress() -> None:
    frame = random_frame(np.random.default_rng(4))
    frame.update(InitializeProgress=40.0, FrameCount=7, msg="warming up")
    r = Tac3DReassembler()
    out = [r.feed(d) for d in encode_tac3d_frame(frame, serial=1)]
    assert out[-1] is None and r.counters.initializing == 1 and r.counters.rejected == 0
    frame.update(InitializeProgress=100.0, index=1812)
    got = [r.feed(d) for d in encode_tac3d_frame(frame, serial=2)][-1]
    assert got is not None
    assert got["InitializeProgress"] == 100.0 and got["FrameCount"] == 7 and got["message"] == "warming up"


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"3D_Forces": None}, "3D_Forces"),
        ({"SN": 17}, "SN"),
        ({"3D_Normals": np.zeros(1200)}, "2-D"),
        ({"3D_Forces": np.full((400, 3), np.nan)}, "NaN"),
        ({"timestamp": float("inf")}, "timestamp"),
        ({"msg": "x" * 2000}, "header"),
    ],
)
def test_encode_refuses_bad_frames(change: dict, match: str) -> None:
    frame = random_frame(np.random.default_rng(5))
    for k, v in change.items():
        if v is None:
            del frame[k]
        else:
            frame[k] = v
    with pytest.raises(Tac3DEncodeError, match=match):
        encode_tac3d_frame(frame, serial=1)


# ------------------------------------------------------------------------------------------------ bad input


@pytest.fixture
def good() -> list[bytes]:
    return encode_tac3d_frame(random_frame(np.random.default_rng(6)), serial=42)


def feed_all(r: Tac3DReassembler, datagrams: list[bytes], t: float = 0.0) -> list[dict]:
    return [f for d in datagrams if (f := r.feed(d, ("127.0.0.1", 9), t)) is not None]


def with_header(datagrams: list[bytes], header_text: bytes) -> list[bytes]:
    serial, n_data, _ = parse_datagram_header(datagrams[0])
    return [TAC3D_DATAGRAM_HEADER.pack(serial, n_data, 0) + header_text, *datagrams[1:]]


def test_short_and_oversized_datagrams(good: list[bytes]) -> None:
    r = Tac3DReassembler()
    assert r.feed(b"") is None and r.feed(b"\x01\x02\x03") is None
    only(r.counters, "short", 2)
    r = Tac3DReassembler()
    assert r.feed(good[1] + b"\x00") is None
    only(r.counters, "oversized")
    assert feed_all(r, good)  # the genuine frame still assembles


def test_malformed_header_index_beyond_count(good: list[bytes]) -> None:
    r = Tac3DReassembler()
    assert r.feed(TAC3D_DATAGRAM_HEADER.pack(42, 3, 4) + b"x") is None
    only(r.counters, "bad_index")


def test_truncated_chunk_is_rejected_and_the_partial_frame_times_out(good: list[bytes]) -> None:
    r = Tac3DReassembler(partial_timeout_s=1.0)
    bad = list(good)
    bad[5] = bad[5][:-100]
    assert feed_all(r, bad, t=0.0) == []
    only(r.counters, "bad_chunk_size")
    assert r.pending_frames == 1
    r.expire(0.9)
    assert r.pending_frames == 1
    r.expire(1.1)
    assert r.pending_frames == 0 and r.counters.timeout == 1


def test_lost_datagram_partial_dropped_after_timeout(good: list[bytes]) -> None:
    r = Tac3DReassembler(partial_timeout_s=1.0)
    assert feed_all(r, good[:10] + good[11:], t=0.0) == []
    assert r.pending_frames == 1 and r.counters.rejected == 0
    r.feed(b"", None, 1.5)  # any later datagram (even a bad one) expires old partials
    assert r.pending_frames == 0 and r.counters.timeout == 1
    assert r.feed(good[10], None, 1.6) is None  # the lost datagram arriving late is not a frame
    assert r.counters.late == 1 and r.pending_frames == 0


def test_reordered_datagrams_assemble_but_reordered_frames_are_stale() -> None:
    rng = np.random.default_rng(7)
    f1, f2 = random_frame(rng, index=100), random_frame(rng, index=101)
    d1, d2 = encode_tac3d_frame(f1, serial=1), encode_tac3d_frame(f2, serial=2)
    r = Tac3DReassembler()
    interleaved = [d for pair in zip(d1, d2, strict=True) for d in pair][::-1]
    got = feed_all(r, interleaved[:-1])  # completes frame 101; frame 100 still lacks its header datagram
    got += feed_all(r, interleaved[-1:])
    assert [f["index"] for f in got] == [101]  # frame 101 completed first, so 100 is stale
    only(r.counters, "stale")
    assert_bit_exact(got[0], f2)


def test_duplicate_datagram_is_counted_and_frame_still_assembles(good: list[bytes]) -> None:
    r = Tac3DReassembler()
    got = feed_all(r, [*good[:3], good[2], *good[3:]])
    assert len(got) == 1
    only(r.counters, "duplicate")
    assert feed_all(r, good[:2]) == []  # a replay of the finished frame
    assert r.counters.late == 2


def test_inconsistent_datagram_count(good: list[bytes]) -> None:
    r = Tac3DReassembler()
    r.feed(good[1])
    serial, n_data, _ = parse_datagram_header(good[2])
    assert r.feed(TAC3D_DATAGRAM_HEADER.pack(serial, n_data + 1, 2) + good[2][8:]) is None
    only(r.counters, "inconsistent")


def test_unknown_sn_rejected_when_sns_are_expected(good: list[bytes]) -> None:
    r = Tac3DReassembler(expected_sns={"HDL1-GWH0021", "HDL1-GWH0022"})
    assert feed_all(r, good) == []
    only(r.counters, "unknown_sn")
    assert len(feed_all(Tac3DReassembler(), good)) == 1


@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
def test_non_finite_values_rejected(bad_value: float) -> None:
    frame = random_frame(np.random.default_rng(8))
    frame["3D_Forces"][17, 2] = bad_value
    r = Tac3DReassembler()
    assert feed_all(r, encode_tac3d_frame(frame, serial=3, allow_non_finite=True)) == []
    only(r.counters, "non_finite")


@pytest.mark.parametrize(
    ("header", "reason"),
    [
        (b"\xff\xfe\x00garbage", "bad_yaml"),
        (b"SN: [unclosed\nindex: {", "bad_yaml"),
        (b"!!python/object/apply:os.system ['echo hi']", "bad_yaml"),
        (b"- just\n- a list\n", "bad_header"),
        (b"SN: 0001\nindex: 1\ntimestamp: 0.5\nmsg: ''\ndata: []\n", "bad_header"),  # unquoted SN -> int
        (b'SN: "A"\nindex: one\ntimestamp: 0.5\ndata: []\n', "bad_header"),
        (b'SN: "A"\nindex: 1\ntimestamp: 0.5\ndata: []\n', "bad_fields"),  # no arrays
        (b'SN: "A"\nindex: 1\ntimestamp: 0.5\ndata:\n- {name: "3D_Forces", type: mat, dtype: f64, width: 3, '
         b"height: 400, offset: 99999999, length: 9600}\n", "bad_fields"),
        (b'SN: "A"\nindex: 1\ntimestamp: 0.5\ndata:\n- {name: "3D_Forces", type: mat, dtype: f64, width: 3, '
         b"height: 400, offset: 0, length: 96}\n", "bad_fields"),
    ],
)
def test_garbage_yaml_and_bad_headers(good: list[bytes], header: bytes, reason: str) -> None:
    r = Tac3DReassembler()
    assert feed_all(r, with_header(good, header)) == []
    only(r.counters, reason)


def test_too_many_partial_frames_evicts_the_oldest() -> None:
    r = Tac3DReassembler(max_pending_frames=4)
    for serial in range(10):
        r.feed(TAC3D_DATAGRAM_HEADER.pack(serial, 2, 1) + b"\x00" * TAC3D_CHUNK_BYTES)
    assert r.pending_frames == 4
    only(r.counters, "evicted", 6)


def test_fuzzed_datagrams_never_raise(good: list[bytes]) -> None:
    rng = np.random.default_rng(9)
    r = Tac3DReassembler(max_pending_frames=8)
    for i in range(3000):
        kind = i % 3
        if kind == 0:
            d = rng.bytes(int(rng.integers(0, 1500)))
        else:
            src = bytearray(good[int(rng.integers(len(good)))])
            for _ in range(int(rng.integers(1, 6))):
                src[int(rng.integers(len(src)))] = int(rng.integers(256))
            d = bytes(src[: int(rng.integers(1, len(src) + 1))]) if kind == 2 else bytes(src)
        r.feed(d, None, i * 1e-3)
    c = r.counters
    assert c.datagrams == 3000 and c.rejected > 0
    assert len(feed_all(Tac3DReassembler(), good)) == 1


# -------------------------------------------------------------------------------------- over UDP, localhost


class RecordingSource:
    """A frame source whose frames (random, keyed by their index) the test can look up afterwards."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.sent: dict[tuple[str, int], dict] = {}
        self.counts: dict[str, int] = {}
        self.lock = threading.Lock()

    def __call__(self, sn: str) -> dict:
        with self.lock:
            k = self.counts.get(sn, 0)
            self.counts[sn] = k + 1
            frame = synthetic_tac3d_frame(sn, press_n=float(self.rng.uniform(0, 8)), index=1000 + k)
            frame["3D_Forces"] = frame["3D_Forces"] + self.rng.normal(scale=1e-3, size=(400, 3))
            self.sent[(sn, 1000 + k)] = frame
            return frame


@pytest.fixture
def rig():
    sns = ["HDL1-GWH0021", "HDL1-GWH0022"]
    rx = Tac3DReceiver(port=0, bind_ip="127.0.0.1", sensors=sns)
    source = RecordingSource(10)
    em = Tac3DEmulator(source, targets={sn: ("127.0.0.1", rx.port) for sn in sns}, rate_hz=60.0,
                       init_frames=4)
    try:
        yield rx, em, source, sns
    finally:
        em.close()
        rx.close()


def test_receiver_gets_bit_exact_frames_from_two_sensors(rig) -> None:
    rx, em, source, sns = rig
    for sn in sns:
        first = rx.wait_for_frame(sn, timeout_s=3.0)
        assert first["index"] >= 1004  # the 4 initializing frames were dropped
        later = rx.wait_for_frame(sn, timeout_s=3.0, newer_than_index=first["index"])
        with source.lock:
            want = source.sent[(sn, later["index"])]
        assert_bit_exact(later, want)
        assert later["SN"] == sn and later["InitializeProgress"] == 100.0
        assert rx.source_address(sn) == em.source_address(sn)
        assert rx.frame_age_s(sn) < 1.0
    c = rx.counters()
    assert c.rejected == 0 and c.initializing >= 8 and c.frames >= 4


def test_calibrate_reaches_emulator_and_zeroes_forces(rig) -> None:
    rx, em, source, sns = rig
    sn = sns[0]
    before = rx.wait_for_frame(sn, timeout_s=3.0)
    rx.calibrate(sn)
    assert em.wait_for_calibrations(sn, 1, timeout_s=2.0)
    assert em.calibrations(sns[1]) == 0
    # one frame may have been in flight; the two after it were sent after the $C
    f = rx.wait_for_frame(sn, timeout_s=2.0, newer_than_index=before["index"])
    later = []
    for _ in range(2):
        f = rx.wait_for_frame(sn, timeout_s=2.0, newer_than_index=f["index"])
        later.append(f)
    with source.lock:
        sent = [source.sent[(sn, g["index"])] for g in later]
    offsets = [s["3D_Forces"] - g["3D_Forces"] for s, g in zip(sent, later, strict=True)]
    np.testing.assert_allclose(offsets[0], offsets[1], atol=1e-12)
    assert np.abs(offsets[0][:, 2]).max() > 1e-3  # the field at the $C was subtracted
    for name in ZEROED_FIELDS:
        assert not np.array_equal(later[1][name], sent[1][name]) or not sent[1][name].any(), name
    np.testing.assert_array_equal(later[1]["3D_Positions"], sent[1]["3D_Positions"])  # not re-zeroed


def test_calibrate_unknown_or_silent_sensor_raises(rig) -> None:
    rx, _em, _source, _sns = rig
    with pytest.raises(Tac3DUnknownSensorError, match="HDL1-GWH0021"):
        rx.calibrate("DL1-XXXX")
    with pytest.raises(Tac3DUnknownSensorError):
        rx.get_frame("DL1-XXXX")


def test_receiver_watchdog_and_timeout() -> None:
    with Tac3DReceiver(port=0, bind_ip="127.0.0.1", sensors=["A"]) as rx:
        assert rx.get_frame("A") is None and rx.frame_age_s("A") == float("inf")
        with pytest.raises(SensorTimeoutError, match="'A'"):
            rx.wait_for_frame("A", timeout_s=0.1)
        with Tac3DEmulator(lambda sn: synthetic_tac3d_frame(sn), targets={"A": ("127.0.0.1", rx.port)},
                           rate_hz=100.0, init_frames=0):
            rx.wait_for_frame("A", timeout_s=2.0)
        time.sleep(0.15)
        assert rx.frame_age_s("A") > 0.1


def test_receiver_survives_bad_datagrams_over_the_socket() -> None:
    with Tac3DReceiver(port=0, bind_ip="127.0.0.1", partial_timeout_s=0.2) as rx:
        frame = random_frame(np.random.default_rng(11))
        datagrams = encode_tac3d_frame(frame, serial=5)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for d in [b"x", b"\x00" * 3000, *datagrams[:-1]]:
                s.sendto(d, ("127.0.0.1", rx.port))
            time.sleep(0.4)  # the partial frame expires even with no further traffic
            c = rx.counters()
            assert (c.short, c.oversized, c.timeout) == (1, 1, 1)
            for d in encode_tac3d_frame(frame, serial=6):
                s.sendto(d, ("127.0.0.1", rx.port))
            got = rx.wait_for_frame(SN, timeout_s=2.0)
        assert_bit_exact(got, frame)


def test_twin_real_imports_no_simulator_or_vendor_sdk() -> None:
    import subprocess
    import sys

    code = (
        "import importlib.abc, sys\n"
        "BLOCKED = ('pybullet', 'pybullet_data', 'PyTac3D', 'rtde_control', 'rtde_receive', 'vtk', 'cv2')\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in BLOCKED:\n"
        "            raise ImportError(name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import twin.real, twin.real.errors, twin.real.tac3d_protocol, twin.real.tac3d_receiver\n"
        "import twin.emulators.tac3d_emulator, twin.real.robotiq_client, twin.emulators.robotiq_server\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_vendor_adapter_without_the_sdk_says_how_to_install(monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "PyTac3D", None)  # as if pytac3d were not installed
    with pytest.raises(Tac3DSdkUnavailableError, match="hardware"):
        VendorTac3DReceiver(port=0, bind_ip="127.0.0.1")
    with pytest.raises(ValueError, match="known: builtin, vendor"):
        make_tac3d_source("pytac3d")
    rx = make_tac3d_source("builtin", port=0, bind_ip="127.0.0.1")
    rx.close()


def test_receiver_over_a_lossy_reordering_duplicating_link() -> None:
    with Tac3DReceiver(port=0, bind_ip="127.0.0.1", sensors=["A"], partial_timeout_s=0.1) as rx:
        link = LinkImpairment(drop_probability=0.01, duplicate_probability=0.05, shuffle=True, seed=3)
        with Tac3DEmulator(lambda sn: synthetic_tac3d_frame(sn, press_n=2.0),
                           targets={"A": ("127.0.0.1", rx.port)}, rate_hz=100.0, init_frames=0,
                           impairment=link) as em:
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                c = rx.counters()
                if c.frames >= 10 and c.duplicate >= 1 and c.timeout >= 1:
                    break
                time.sleep(0.05)
            em.send_raw("A", b"\x01\x02")  # also from the sensor's own address
            time.sleep(0.1)
        c = rx.counters()
        assert c.frames >= 10 and c.duplicate >= 1 and c.timeout >= 1 and c.short == 1, c
        assert c.bad_chunk_size == c.bad_yaml == c.bad_fields == c.non_finite == 0
        assert rx.get_frame("A")["3D_ResultantForce"][0, 2] == pytest.approx(-2.0)
