"""The live Foxglove sink alone (no runtime): what a Foxglove client on foxglove-sdk's port is told
and sent — the server's name, each channel with its topic, encodings and schema, and the messages
with their log times. Quick (well under a second) so `make mutate`'s record group runs it per
mutant; tests/test_record.py::test_foxglove_live_serves_the_same_channels does the same through a
running sim session (a few seconds)."""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct

import foxglove
import pytest
import websockets
from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf.descriptor_pb2 import FileDescriptorSet

from rf.record.sinks import FoxgloveLiveSink

SUBPROTOCOL = "foxglove.sdk.v1"
# Not 127.0.0.1 (foxglove-sdk's own default host): the sink must bind where it is told.
HOST = "127.0.0.2"
COMMAND_SCHEMA = {"type": "object", "properties": {"linear_mps": {"type": "number"}}}


def free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@pytest.fixture
def live():
    port = free_port(HOST)
    sink = FoxgloveLiveSink(HOST, port)
    # A channel in foxglove-sdk's default context, as another part of the process might log into:
    # the sink's server (its own context) must not serve it.
    stranger = foxglove.Channel("/not-ours", message_encoding="json")
    try:
        yield sink, port
    finally:
        stranger.close()
        sink.close()


def test_the_live_sink_serves_its_channels_with_their_schemas_and_the_messages_with_their_log_times(live) -> None:
    sink, port = live
    assert sink.port == port  # the port asked for, not foxglove-sdk's default 8765
    # Registered before the client connects: advertised to it on connection.
    log_bytes = sink.write_proto("/events", Log(message="first"), 1_000, 10)
    sink.write_json("/command", "rf.Command", COMMAND_SCHEMA, {"linear_mps": 0.0}, 2_000, 20)
    log_message, command = Log(message="bump"), {"linear_mps": 0.25}

    async def client() -> tuple[dict, dict, dict[int, tuple[int, bytes]]]:
        async with websockets.connect(f"ws://{HOST}:{port}", subprotocols=[SUBPROTOCOL]) as ws:
            info = json.loads(await asyncio.wait_for(ws.recv(), 10))
            channels: dict[str, dict] = {}
            while not {"/events", "/command"} <= set(channels):
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                assert msg["op"] == "advertise", msg
                channels.update({c["topic"]: c for c in msg["channels"]})
            subscriptions = {1: channels["/events"]["id"], 2: channels["/command"]["id"]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": sub, "channelId": channel} for sub, channel in subscriptions.items()]}))
            got: dict[int, tuple[int, bytes]] = {}
            # The server sends nothing back for a subscription: log again until both messages come
            # (those logged before the server took the subscription go to nobody).
            while len(got) < 2:
                sink.write_proto("/events", log_message, 3_000_000_001, 30)
                sink.write_json("/command", "rf.Command", COMMAND_SCHEMA, command, 4_000_000_002, 40)
                try:
                    while len(got) < 2:
                        msg = await asyncio.wait_for(ws.recv(), 0.2)
                        assert isinstance(msg, bytes) and msg[0] == 1, msg  # MessageData
                        sub, log_ns = struct.unpack_from("<IQ", msg, 1)
                        got[sub] = (log_ns, msg[1 + 4 + 8:])
                except asyncio.TimeoutError:
                    pass
            return info, channels, got

    info, channels, got = asyncio.run(asyncio.wait_for(client(), 30))
    assert info["op"] == "serverInfo" and info["name"] == "reality-fusion"
    assert set(channels) == {"/events", "/command"}  # not the default context's /not-ours
    events, commands = channels["/events"], channels["/command"]
    assert (events["encoding"], events["schemaName"], events["schemaEncoding"]) == ("protobuf", "foxglove.Log", "protobuf")
    descriptors = FileDescriptorSet.FromString(base64.b64decode(events["schema"]))
    assert any(f.name == "foxglove/Log.proto" for f in descriptors.file)
    assert (commands["encoding"], commands["schemaName"], commands["schemaEncoding"]) == ("json", "rf.Command", "jsonschema")
    assert json.loads(commands["schema"]) == COMMAND_SCHEMA
    # Each message as written, with its log time (receipt), not the time it was sent.
    assert got[1] == (3_000_000_001, log_message.SerializeToString())
    assert got[2] == (4_000_000_002, json.dumps(command).encode())
    assert log_bytes == len(Log(message="first").SerializeToString())
