"""--foxglove: the run streamed over the Foxglove WebSocket protocol by the foxglove-sdk, with a
recording's channels and schemas; checked with a plain websockets client (the protocol's
serverInfo, advertise, subscribe and binary message data). Skipped without the foxglove extra."""

from __future__ import annotations

import asyncio
import json
import struct
import threading

import pytest

pytest.importorskip("foxglove")

from twin.backend import make_backend
from twin.recording.live import FoxgloveLive
from twin.runner import Runner
from twin.scenario import backend_config, load_scenario


def test_the_live_view_advertises_a_recordings_channels_and_streams_ticks() -> None:
    import websockets

    live = FoxgloveLive(port=0)
    sc = load_scenario("pick_cup")
    backend = make_backend("sim")
    backend.configure(backend_config(sc, seed=0, headless=True))
    done = threading.Event()

    def run() -> None:
        try:
            Runner(backend, sc, seed=0, pacing="realtime", duration_s=2.0, sinks=[live]).run()
        finally:
            done.set()

    async def client() -> tuple[dict[str, dict], dict]:
        url = f"ws://127.0.0.1:{live.port}"
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            channels: dict[str, dict] = {}
            while not {"/controller", "/tf", "/tactile/left/field"} <= set(channels):
                m = json.loads(await asyncio.wait_for(ws.recv(), 5))
                if m.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
            controller_id = channels["/controller"]["id"]
            sub = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": controller_id}]}
            await ws.send(json.dumps(sub))
            while True:
                m = await asyncio.wait_for(ws.recv(), 5)
                if isinstance(m, bytes) and m[0] == 1:  # message data: op, subscription id, log time, payload
                    (sub_id,) = struct.unpack_from("<I", m, 1)
                    assert sub_id == 7
                    return channels, json.loads(m[13:])

    t = threading.Thread(target=run, daemon=True)
    t.start()
    try:
        channels, controller = asyncio.run(client())
    finally:
        done.wait(10)
        live.close()
        backend.close()
    assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert channels["/tactile/left/field"]["schemaName"] == "foxglove.PointCloud"
    assert channels["/controller"]["schemaName"] == "gentle_grasp.Controller"
    assert controller["phase"] in ("reach", "load", "lift", "hold") and "cf_target" in controller
    assert live.errors == 0 and live.messages_sent > 0


def test_the_live_view_refuses_a_non_loopback_address() -> None:
    """The Foxglove server authenticates nobody: loopback only, a one-line error otherwise."""
    from twin.errors import TwinError

    with pytest.raises(TwinError, match="loopback only"):
        FoxgloveLive(host="0.0.0.0", port=0)


def test_a_client_that_joins_late_gets_the_robot_model() -> None:
    """The URDFs are sent again when a client subscribes to them, so the 3D panels draw the robot for a
    viewer that connects in the middle of a run."""
    import time

    import websockets

    live = FoxgloveLive(port=0)
    sc = load_scenario("pick_cup")
    backend = make_backend("sim")
    backend.configure(backend_config(sc, seed=0, headless=True))
    done = threading.Event()
    t = threading.Thread(target=lambda: (Runner(backend, sc, seed=0, pacing="realtime", duration_s=3.0,
                                                sinks=[live]).run(), done.set()), daemon=True)  # fmt: skip
    t.start()

    async def client() -> dict:
        url = f"ws://127.0.0.1:{live.port}"
        async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            channels: dict[str, dict] = {}
            while "/robot_description/arm" not in channels:
                m = json.loads(await asyncio.wait_for(ws.recv(), 5))
                if m.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
            cid = channels["/robot_description/arm"]["id"]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": cid}]}))
            while True:
                m = await asyncio.wait_for(ws.recv(), 5)
                if isinstance(m, bytes) and m[0] == 1 and struct.unpack_from("<I", m, 1)[0] == 3:
                    return json.loads(m[13:])

    try:
        time.sleep(1.0)  # the run's first ticks, and its first sending of the URDFs, are past
        assert live.messages_sent > 0
        description = asyncio.run(client())
    finally:
        done.wait(10)
        live.close()
        backend.close()
    assert "<robot" in description["data"] and "ur5e" in description["data"].lower()
