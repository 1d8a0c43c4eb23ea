"""A Foxglove WebSocket client for the tests (the protocol's subscribe and message-data frames, protobuf decoded from
the advertised schema): what a Foxglove app would see of a live view."""

import asyncio
import base64
import json
import struct
import time

from agent.view import protobuf_decoder


async def _watch(port: int, done, deadline_s: float, topics: tuple[str, ...]) -> dict:
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                  max_size=None) as ws:
        # foxglove-sdk 0.30 names the Foxglove WebSocket protocol foxglove.sdk.v1 (foxglove.websocket.v1 before)
        assert ws.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        channels, subs, seen = {}, {}, {"info": info, "scenes": 0, "metrics": [], "entities": {}}
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            msg = await asyncio.wait_for(ws.recv(), timeout=max(0.1, end - time.monotonic()))
            if isinstance(msg, str):
                m = json.loads(msg)
                if m["op"] == "advertise":
                    new = []
                    for ch in m["channels"]:
                        channels[ch["id"]] = ch
                        if ch["topic"] in topics:
                            sid = len(subs) + 1
                            subs[sid] = ch
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            assert msg[0] == 0x01  # message data: subscription id, log time, payload
            sid, _ = struct.unpack_from("<IQ", msg, 1)
            ch, payload = subs[sid], msg[13:]
            seen["topics"] = {c["topic"] for c in channels.values()}
            if ch["topic"] == "/metrics":
                seen["metrics"].append(json.loads(payload))
                continue
            if ch["topic"] != "/scene":
                continue
            scene = protobuf_decoder(ch["schemaName"], base64.b64decode(ch["schema"]))(payload)
            seen["scenes"] += 1
            seen["entities"] = {e.id: e for e in scene.entities}
            if done(seen):
                return seen
    raise AssertionError(f"the view never showed what was awaited in {deadline_s} s ({seen['scenes']} scenes, last "
                         f"entities {sorted(seen['entities'])})")


def watch(port: int, done, deadline_s: float = 60.0, topics: tuple[str, ...] = ("/scene", "/metrics")) -> dict:
    """Subscribe to ``topics`` of the live view on ``port`` until ``done(seen)`` holds for a decoded /scene; ``seen``
    has the server's info, every advertised topic, the last scene's entities by id and the /metrics received."""
    return asyncio.run(_watch(port, done, deadline_s, topics))
