"""The vendor SDK (PyTac3D.Sensor, pytac3d 3.3.0.9) receives the emulator's frames bit-exactly, and its
calibrate() reaches the emulator. Skipped if the SDK (the ``hardware`` extra) is not installed.

The SDK binds every interface; :class:`VendorTac3DReceiver` (``bind_ip="127.0.0.1"``) forces its UDP manager
onto the loopback. The SDK's package import pulls vtk, vedo, opencv, ruamel.yaml, ... (about 1 s).
"""

from __future__ import annotations

import threading
import time
import warnings

import numpy as np
import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    PyTac3D = pytest.importorskip("PyTac3D", reason="the Tac3D vendor SDK (pytac3d) is not installed")

from twin.emulators.tac3d_emulator import Tac3DEmulator, synthetic_tac3d_frame
from twin.real.errors import Tac3DUnknownSensorError
from twin.real.tac3d_protocol import TAC3D_REQUIRED_FIELDS, Tac3DReassembler, encode_tac3d_frame
from twin.real.tac3d_receiver import Tac3DReceiver, VendorTac3DReceiver

SNS = ("AD2-0065L", "0001")  # "0001" would be an int if the header did not quote it


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


class RecordingSource:
    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.sent: dict[tuple[str, int], dict] = {}
        self.counts: dict[str, int] = {}
        self.lock = threading.Lock()

    def __call__(self, sn: str) -> dict:
        with self.lock:
            k = self.counts.get(sn, 0)
            self.counts[sn] = k + 1
            frame = synthetic_tac3d_frame(sn, press_n=float(self.rng.uniform(0.5, 8)), index=500 + k,
                                          timestamp_s=10.0 + k / 30.0 + 1e-9 * self.rng.random())
            for name in TAC3D_REQUIRED_FIELDS:
                frame[name] = frame[name] + self.rng.normal(scale=1e-6, size=frame[name].shape)
            self.sent[(sn, 500 + k)] = frame
            return frame


@pytest.fixture
def sdk_rig():
    sdk = VendorTac3DReceiver(port=0, bind_ip="127.0.0.1", max_queue_size=5)
    assert isinstance(sdk.sensor, PyTac3D.Sensor)
    source = RecordingSource(3)
    em = Tac3DEmulator(source, targets={sn: ("127.0.0.1", sdk.port) for sn in SNS}, rate_hz=60.0,
                       init_frames=5)
    try:
        yield sdk, em, source
    finally:
        em.close()
        sdk.close()
        assert not sdk.sensor._UDP.thread.is_alive() and not sdk.receiving


def test_sdk_receives_bit_exact_frames(sdk_rig) -> None:
    sdk, _em, source = sdk_rig
    assert sdk.receiving
    for sn in SNS:
        first = sdk.wait_for_frame(sn, timeout_s=3.0)
        assert first["index"] >= 505  # the SDK dropped the frames with InitializeProgress < 100
        frame = sdk.wait_for_frame(sn, timeout_s=3.0, newer_than_index=first["index"])
        with source.lock:
            want = source.sent[(sn, frame["index"])]
        assert frame["SN"] == sn and isinstance(frame["SN"], str)
        assert frame["sendTimestamp"] == want["timestamp"]  # exact float through YAML (ruamel ScalarFloat)
        assert frame["message"] == "" and frame["InitializeProgress"] == 100.0
        for name in TAC3D_REQUIRED_FIELDS:
            assert frame[name].dtype == np.float64 and frame[name].shape == want[name].shape
            np.testing.assert_array_equal(bits(frame[name]), bits(want[name]), err_msg=name)


def test_sdk_getframe_fifo_matches_our_decoder(sdk_rig) -> None:
    """The SDK's own getFrame(SN) (a FIFO of maxQSize frames, oldest first) yields the same dict as our
    reassembler decodes from the same datagrams: same keys in the same order, bit-exact arrays."""
    sdk, em, source = sdk_rig
    sn = SNS[0]
    sdk.wait_for_frame(sn, timeout_s=3.0)
    time.sleep(0.2)  # > maxQSize frames at 60 Hz: the queue holds the 5 oldest-of-newest
    # read the FIFO with its producer stopped: the SDK trims it by a qsize() check and then a blocking
    # get(), so a getFrame() between the two leaves its receive thread blocked for good
    em.close()
    sdk.close()
    got = [f for _ in range(10) if (f := sdk.sensor.getFrame(sn)) is not None]
    assert 1 <= len(got) <= 6
    idx = [f["index"] for f in got]
    assert idx == sorted(idx)
    ours = Tac3DReassembler()
    with source.lock:
        want = source.sent[(sn, got[-1]["index"])]
    mine = next(f for d in encode_tac3d_frame({**want, "InitializeProgress": 100.0}, serial=1)
                if (f := ours.feed(d)) is not None)
    assert list(mine) == list(got[-1])
    for name in TAC3D_REQUIRED_FIELDS:
        np.testing.assert_array_equal(bits(mine[name]), bits(got[-1][name]))


def test_sdk_calibrate_reaches_emulator(sdk_rig) -> None:
    sdk, em, _source = sdk_rig
    for sn in SNS:
        sdk.wait_for_frame(sn, timeout_s=3.0)
    sdk.calibrate(SNS[1])
    assert em.wait_for_calibrations(SNS[1], 1, timeout_s=2.0)
    assert em.calibrations(SNS[0]) == 0
    sdk.sensor.calibrate(SNS[0])  # the SDK's own method, directly
    assert em.wait_for_calibrations(SNS[0], 1, timeout_s=2.0)
    with pytest.raises(Tac3DUnknownSensorError):
        sdk.calibrate("DL1-NEVER-SEEN")


def test_builtin_and_sdk_receivers_agree_side_by_side() -> None:
    """One emulated sensor per receiver; both get frames and $C from either receiver reaches its sensor."""
    source = RecordingSource(4)
    with Tac3DReceiver(port=0, bind_ip="127.0.0.1") as ours, \
            VendorTac3DReceiver(port=0, bind_ip="127.0.0.1") as sdk, \
            Tac3DEmulator(source, targets={"L": ("127.0.0.1", ours.port), "R": ("127.0.0.1", sdk.port)},
                          rate_hz=60.0, init_frames=2) as em:
        fl = ours.wait_for_frame("L", timeout_s=3.0)
        fr = sdk.wait_for_frame("R", timeout_s=3.0)
        assert set(fl) == set(fr)
        ours.calibrate("L")
        sdk.calibrate("R")
        assert em.wait_for_calibrations("L") and em.wait_for_calibrations("R")
