"""Where the recorder's messages go: an MCAP file, or Foxglove's live websocket server.

Both take the same channels (`rf.record.channels`): a topic is registered once with its schema
(protobuf FileDescriptorSet or JSON Schema), then messages are already-serialised bytes with a
log time (receipt, wall clock) and a publish time (capture, the link's clock) in nanoseconds.
Called from the recorder's writer thread only.
"""

from __future__ import annotations

import abc
import json
import pathlib
from typing import Any

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from rf.private_files import open_private

PROFILE = "reality-fusion"


class Sink(abc.ABC):
    def __init__(self) -> None:
        self._channels: dict[str, Any] = {}

    def write_proto(self, topic: str, message: Any, log_ns: int, publish_ns: int) -> int:
        """Write one protobuf message; returns its size in bytes."""
        channel = self._channels.get(topic)
        if channel is None:
            name = type(message).DESCRIPTOR.full_name
            schema = build_file_descriptor_set(type(message)).SerializeToString()
            channel = self._channels[topic] = self._register(topic, name, SchemaEncoding.Protobuf, schema, MessageEncoding.Protobuf)
        data = message.SerializeToString()
        self._write(channel, data, log_ns, publish_ns)
        return len(data)

    def write_json(self, topic: str, schema_name: str, schema: dict, payload: dict, log_ns: int, publish_ns: int) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._register(
                topic, schema_name, SchemaEncoding.JSONSchema, json.dumps(schema).encode(), MessageEncoding.JSON)
        data = json.dumps(payload).encode()
        self._write(channel, data, log_ns, publish_ns)
        return len(data)

    @abc.abstractmethod
    def _register(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes, message_encoding: str) -> Any:
        """A channel handle for `topic`."""

    @abc.abstractmethod
    def _write(self, channel: Any, data: bytes, log_ns: int, publish_ns: int) -> None: ...

    def flush(self) -> int | None:
        """Make what was written durable (MCAP: close the chunk, flush to the OS); the bytes that
        took in the file (None: not a file)."""
        return None

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A named metadata record (MCAP: in the summary section)."""

    @abc.abstractmethod
    def close(self) -> None: ...


class McapSink(Sink):
    """A chunked (zstd) MCAP file; `close()` writes the summary and footer."""

    def __init__(self, path: pathlib.Path, chunk_size_bytes: int, metadata: dict[str, str] | None = None) -> None:
        super().__init__()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open_private(path, "xb")  # owner-only, and never overwrite a recording
        self._writer = Writer(self._file, chunk_size=chunk_size_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="reality-fusion rf.record")
        if metadata:
            self._writer.add_metadata("session", metadata)
        self._writer.flush()

    def _register(self, topic, schema_name, schema_encoding, schema, message_encoding):
        schema_id = self._writer.register_schema(schema_name, schema_encoding, schema)
        return self._writer.register_channel(topic=topic, message_encoding=message_encoding, schema_id=schema_id)

    def _write(self, channel, data, log_ns, publish_ns):
        self._writer.add_message(channel_id=channel, log_time=log_ns, publish_time=publish_ns, data=data)

    def flush(self) -> int:
        before = self._file.tell()
        self._writer.flush()
        return self._file.tell() - before

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()


class FoxgloveLiveSink(Sink):
    """The channels served live by `foxglove-sdk`'s websocket server on loopback. foxglove-sdk checks
    no Origin and takes only the `foxglove.sdk.v1` subprotocol, so clients reach it through the app's
    `/api/v1/foxglove` (`server.routes.foxglove_proxy`: the browser guard, the token, and
    `foxglove.websocket.v1` too), and `server.recording` puts it on a port browsers refuse."""

    def __init__(self, host: str, port: int) -> None:
        import foxglove

        super().__init__()
        self._foxglove = foxglove
        self._context = foxglove.Context()  # our own: nothing else in the process logs into it
        self.server = foxglove.start_server(name="reality-fusion", host=host, port=port, context=self._context)

    @property
    def port(self) -> int:
        return self.server.port

    def _register(self, topic, schema_name, schema_encoding, schema, message_encoding):
        return self._foxglove.Channel(
            topic, schema=self._foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema),
            message_encoding=message_encoding, context=self._context,
        )

    def _write(self, channel, data, log_ns, publish_ns):
        channel.log(data, log_time=log_ns)

    def close(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self.server.stop()
