"""The compact tactile encoding (twin/recording/proto.py) and the recorder's own thread: every array comes
back bit for bit whatever its values, each chunk decodes on its own, old JSON recordings still read, and a
disk slower than the loop costs counted ticks, never the loop's time."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from twin.backend import TACTILE_RESOLUTION, at_sensor_precision, make_backend
from twin.offthread import OffThread
from twin.recording import Recorder, decode_frame, read_recording
from twin.recording.proto import TactileDecoder, TactileEncoder
from twin.runner import Runner
from twin.scenario import backend_config, load_scenario

COMMON = {"tick": 0, "time_s": 0.0, "wall_s": 0.0}


def _frame(rng: np.random.Generator, **arrays: np.ndarray) -> dict:
    f = {"SN": "AD2-0001L", "index": 7, "sendTimestamp": 1.5, "recvTimestamp": None, "message": ""}
    f.update(arrays)
    return f


def _same(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for k, v in b.items():
        if isinstance(v, np.ndarray):
            assert a[k].dtype == v.dtype and a[k].shape == v.shape and a[k].tobytes() == v.tobytes(), k
        else:
            assert a[k] == v, k


def _round_trip(frames: list[dict], restart_every: int = 0) -> list[dict]:
    enc, dec = TactileEncoder(), TactileDecoder()
    out = []
    for i, f in enumerate(frames):
        if restart_every and i % restart_every == 0:
            enc.restart()
            dec.restart()
        data = enc.encode(f, sensor=0, fresh=True, common=COMMON, obs_time_s=0.0)
        out.append(decode_frame(dec.decode(data)))
    return out


def test_every_kind_of_array_comes_back_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    grid = at_sensor_precision({"3D_Forces": rng.normal(0, 0.01, (400, 3)),
                                "3D_Positions": rng.normal(10, 1, (400, 3))})  # fmt: skip
    off_grid = rng.normal(0, 1, (400, 3))  # a backend that does not round: float64 as it is
    f32_exact = rng.normal(0, 1, (400, 3)).astype(np.float32).astype(np.float64)
    odd = np.array([[np.nan, np.inf, -0.0], [0.0, -np.inf, 5e-324]])
    first = {**grid, "3D_Displacements": off_grid, "3D_Normals": f32_exact,
             "3D_ResultantForce": odd}  # fmt: skip
    second = {"3D_Forces": grid["3D_Forces"].astype(">f8"), "3D_Normals": f32_exact.astype(np.float32),
              "counts": np.arange(12, dtype=np.int32).reshape(4, 3),
              "3D_Displacements": off_grid.T}  # fmt: skip
    frames = [_frame(rng, **first), _frame(rng, **second)]
    for got, want in zip(_round_trip(frames), frames, strict=True):
        native = {k: v.astype(v.dtype.newbyteorder("=")) if isinstance(v, np.ndarray) else v
                  for k, v in want.items()}  # fmt: skip
        _same(got, native)


def test_on_grid_arrays_are_integers_and_repeats_are_marked_unchanged() -> None:
    from twin.recording.proto import TactileFrame

    rng = np.random.default_rng(0)
    normals = np.tile([0.0, 0.0, 1.0], (400, 1))
    frames = [at_sensor_precision({"3D_Forces": rng.normal(0, 5e-4, (400, 3)), "3D_Normals": normals})
              for _ in range(3)]  # fmt: skip
    enc = TactileEncoder()
    msgs = [TactileFrame.FromString(enc.encode(f, sensor=0, fresh=None, common=COMMON, obs_time_s=0.0))
            for f in frames]  # fmt: skip
    first, second = ({a.name: a for a in m.arrays} for m in msgs[:2])
    assert first["3D_Forces"].scale == TACTILE_RESOLUTION["3D_Forces"]
    assert len(first["3D_Forces"].codes) == 1200
    assert not first["3D_Forces"].data and second["3D_Forces"].delta
    assert second["3D_Normals"].unchanged and not second["3D_Normals"].codes
    # small integers: a few bytes a value, where the float64 array is eight
    assert len(msgs[1].SerializeToString()) < 1200 * 3


def test_each_chunk_decodes_on_its_own() -> None:
    """The writer restarts the encoder at every chunk: a reader that starts at a chunk (an indexed reader
    seeking, a viewer) needs nothing before it."""
    rng = np.random.default_rng(1)
    normals = np.tile([0.0, 0.0, 1.0], (400, 1))
    frames = [at_sensor_precision({"3D_Forces": rng.normal(0, 5e-4, (400, 3)), "3D_Normals": normals})
              for _ in range(9)]  # fmt: skip
    enc = TactileEncoder()
    data = []
    for i, f in enumerate(frames):
        if i % 3 == 0:
            enc.restart()
        data.append(enc.encode(f, sensor=0, fresh=None, common=COMMON, obs_time_s=0.0))
    fresh = TactileDecoder()  # starts at the third chunk
    for d, f in zip(data[6:], frames[6:], strict=True):
        _same({k: v for k, v in decode_frame(fresh.decode(d)).items() if k in f}, f)
    with pytest.raises(Exception, match="nothing before it"):
        TactileDecoder().decode(data[1])  # mid-chunk without its start


def test_a_recording_of_a_run_is_small_and_replays_exactly(tmp_path: Path) -> None:
    sc = load_scenario("pick_cup")
    seen, sizes = [], {}
    for encoding in ("json", "protobuf"):
        b = make_backend("sim")
        b.configure(backend_config(sc, seed=0, headless=True))
        path = tmp_path / f"{encoding}.mcap"
        frames: list = []
        keep = frames.append
        with Recorder(path, encoding=encoding) as rec:
            sinks = [rec, lambda s, keep=keep: keep(s.observation.tactile)]
            Runner(b, sc, seed=0, duration_s=2.0, sinks=sinks).run()
        b.close()
        seen.append(frames)
        sizes[encoding] = path.stat().st_size
        back = read_recording(path)
        assert back.complete and back.n_ticks == len(frames)
        for m, fr in zip(back.topic("/tactile/right"), frames, strict=True):
            _same(decode_frame(m), fr[1])
    assert sizes["protobuf"] < sizes["json"] / 2  # the same frames: the encoding alone


class _SlowFile:
    """A file whose writes take ``delay_s`` each: a disk that falls behind."""

    def __init__(self, path: Path, delay_s: float) -> None:
        self._fh, self.delay_s = open(path, "wb"), delay_s

    def write(self, b: bytes) -> int:
        time.sleep(self.delay_s)
        return self._fh.write(b)

    def tell(self) -> int:
        return self._fh.tell()

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def test_a_slow_disk_costs_counted_ticks_not_the_loops_time(tmp_path: Path, monkeypatch) -> None:
    import twin.recording.writer as writer

    sc = load_scenario("pick_cup")
    snaps: list = []
    b = make_backend("sim")
    b.configure(backend_config(sc, seed=0, headless=True))
    Runner(b, sc, seed=0, duration_s=1.0, sinks=[snaps.append]).run()
    b.close()
    monkeypatch.setattr(writer, "_open_output", lambda p: _SlowFile(p, 0.05))
    rec = Recorder(tmp_path / "slow.mcap", max_pending_ticks=4, chunk_size=1)  # a chunk, a write, per tick
    t0 = time.perf_counter()
    for s in snaps:
        rec(s)
    handed_over_s = time.perf_counter() - t0
    rec.close()
    assert rec.ticks_dropped > 0 and rec.ticks_written + rec.ticks_dropped == len(snaps)
    # the caller never waited for the disk: every write alone takes longer than all the hand-overs
    assert handed_over_s < 0.05 * (len(snaps) - rec.ticks_written)
    back = read_recording(tmp_path / "slow.mcap")
    assert back.complete and back.n_ticks == rec.ticks_written


def test_the_worker_runs_calls_in_order_and_refuses_beyond_its_bound() -> None:
    gate = threading.Event()
    done: list[int] = []
    w = OffThread("test", max_pending=2)
    w.submit(gate.wait)  # the worker blocks on this one
    time.sleep(0.05)
    accepted = [w.submit(done.append, i) for i in range(5)]
    assert accepted == [True, True, False, False, False]
    gate.set()
    w.close()
    assert done == [0, 1] and not w.submit(done.append, 9)
