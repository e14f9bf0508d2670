"""A small Foxglove WebSocket client for the tests: the documented ``foxglove.websocket.v1``
protocol over the ``websockets`` package, decoding each message with its advertised schema.

Protocol (the ws-protocol specification of Foxglove): the server's text frames are JSON with
an ``op`` (``serverInfo``, ``advertise`` with ``channels`` = [{id, topic, encoding, schemaName,
schema, schemaEncoding}], ...); the client subscribes with ``{"op": "subscribe",
"subscriptions": [{"id": S, "channelId": C}]}``; each message then comes as a binary frame
``opcode 0x01 · subscription id (u32 LE) · log time ns (u64 LE) · payload``. A ``protobuf``
schema is a base64 ``FileDescriptorSet``; a ``jsonschema`` schema is JSON text.
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
from dataclasses import dataclass, field
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

# foxglove-sdk 0.30 accepts only its own name of the protocol, foxglove.sdk.v1 (the frames below are
# those of foxglove.websocket.v1, which Foxglove's apps and older servers speak); both are offered
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01


def protobuf_class(schema_name: str, schema_b64: str) -> Any:
    """The message class of ``schema_name`` built from its FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


@dataclass
class Received:
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    by_topic: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # (log ns, decoded)
    server_info: dict[str, Any] | None = None


async def collect(url: str, wanted: dict[str, int], timeout: float) -> Received:
    """Subscribe to every channel; return once each topic of ``wanted`` has that many messages."""
    import websockets

    got = Received()
    decoders: dict[int, Any] = {}
    subs: dict[int, int] = {}  # subscription id → channel id
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=2**26) as ws:  # type: ignore[arg-type]
        assert ws.subprotocol in SUBPROTOCOLS

        async def loop() -> None:
            async for frame in ws:
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "serverInfo":
                        got.server_info = msg
                    elif msg["op"] == "advertise":
                        new = []
                        for ch in msg["channels"]:
                            got.channels[ch["id"]] = ch
                            decoders[ch["id"]] = _decoder(ch)
                            sid = len(subs) + 1
                            subs[sid] = ch["id"]
                            new.append({"id": sid, "channelId": ch["id"]})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    continue
                opcode = frame[0]
                assert opcode == MESSAGE_DATA, f"unexpected binary opcode {opcode}"
                sid, log_ns = struct.unpack_from("<IQ", frame, 1)
                ch = got.channels[subs[sid]]
                value = decoders[ch["id"]](bytes(frame[13:]))
                got.by_topic.setdefault(ch["topic"], []).append((log_ns, value))
                if all(len(got.by_topic.get(t, [])) >= n for t, n in wanted.items()):
                    return

        try:
            await asyncio.wait_for(loop(), timeout)
        except TimeoutError:
            counts = {t: len(v) for t, v in got.by_topic.items()}
            advertised = sorted(ch["topic"] for ch in got.channels.values())
            raise AssertionError(f"after {timeout} s: {counts}; advertised {advertised}") from None
    return got


def _decoder(ch: dict[str, Any]) -> Any:
    if ch["encoding"] == "protobuf":
        assert ch["schemaEncoding"] == "protobuf"
        cls = protobuf_class(ch["schemaName"], ch["schema"])
        return cls.FromString
    if ch["encoding"] == "json":
        schema = json.loads(ch["schema"]) if ch.get("schema") else {}
        expected = schema.get("type")

        def decode(data: bytes) -> Any:
            doc = json.loads(data)
            assert expected != "object" or isinstance(doc, dict)
            return doc

        return decode
    raise AssertionError(f"channel {ch['topic']}: unknown encoding {ch['encoding']}")
