"""Reading a session recording back: decoded messages in time order, and what the file holds.

A finished recording has a summary (chunk indexes): messages come in log-time order and a seek
jumps straight to the chunk it needs. A recording cut short (the process was killed) has none: it
is read front to back up to the last complete chunk and `complete` is False.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any, Callable, Iterable, Iterator

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Schema
from mcap.well_known import MessageEncoding
from mcap_protobuf.decoder import DecoderFactory

from rf.record import channels as ch


class RecordingError(ValueError):
    """The file is missing or not an MCAP recording (the message says which and why)."""


@dataclasses.dataclass(frozen=True)
class ChannelInfo:
    topic: str
    schema: str
    count: int


@dataclasses.dataclass(frozen=True)
class RecordingInfo:
    path: pathlib.Path
    complete: bool  # False: no summary (cut short); counts are of what could be read
    start_s: float | None
    end_s: float | None
    channels: list[ChannelInfo]
    events: list[tuple[float, str, str]]  # (stamp_s, kind, message)
    metadata: dict[str, str]

    @property
    def duration_s(self) -> float:
        return (self.end_s - self.start_s) if self.start_s is not None and self.end_s is not None else 0.0

    def count(self, topic: str) -> int:
        return next((c.count for c in self.channels if c.topic == topic), 0)


class Recording:
    def __init__(self, path: str | pathlib.Path) -> None:
        self.path = pathlib.Path(path)
        if not self.path.is_file():
            raise RecordingError(f"no recording at {self.path}")
        self._protobuf = DecoderFactory()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        with open(self.path, "rb") as f:
            try:
                reader = SeekingReader(f)
            except McapError as exc:
                raise RecordingError(f"{self.path} is not an MCAP file: {exc}") from None
            try:
                summary = reader.get_summary()
            except Exception:  # no footer: cut short
                summary = None
        self.complete = summary is not None and len(summary.chunk_indexes) > 0
        self._summary = summary

    def _decode(self, schema: Schema | None, encoding: str, data: bytes) -> Any:
        if encoding == MessageEncoding.JSON:
            return json.loads(data)
        if schema is None:
            raise RecordingError(f"{self.path}: a {encoding} channel without a schema")
        decoder = self._decoders.get(schema.id)
        if decoder is None:
            decoder = self._protobuf.decoder_for(encoding, schema)
            if decoder is None:
                raise RecordingError(f"{self.path}: no decoder for {encoding} / {schema.name}")
            self._decoders[schema.id] = decoder
        return decoder(data)

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None) -> Iterator[tuple[str, int, Any]]:
        """(topic, log_time_ns, decoded message), in log-time order (file order when cut short)."""
        topics = list(topics) if topics is not None else None
        with open(self.path, "rb") as f:
            if self.complete:
                source = SeekingReader(f).iter_messages(topics=topics, starting_at=start_ns, log_time_order=True)
                for schema, channel, message in source:
                    yield channel.topic, message.log_time, self._decode(schema, channel.message_encoding, message.data)
                return
            source = NonSeekingReader(f).iter_messages(topics=topics, starting_at=start_ns, log_time_order=False)
            try:
                for schema, channel, message in source:
                    yield channel.topic, message.log_time, self._decode(schema, channel.message_encoding, message.data)
            except McapError:  # the record the process was writing when it died: the end of what is there
                return

    def metadata(self) -> dict[str, str]:
        if not self.complete:
            return {}
        with open(self.path, "rb") as f:
            merged: dict[str, str] = {}
            for record in SeekingReader(f).iter_metadata():
                merged.update(record.metadata)
            return merged

    def info(self) -> RecordingInfo:
        """Channels with their schemas and counts, time span and the events (reads the whole file)."""
        counts: dict[str, int] = {}
        schemas: dict[str, str] = {}
        events: list[tuple[float, str, str]] = []
        start_ns = end_ns = None
        with open(self.path, "rb") as f:
            reader = SeekingReader(f) if self.complete else NonSeekingReader(f)
            try:
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    counts[channel.topic] = counts.get(channel.topic, 0) + 1
                    schemas[channel.topic] = schema.name if schema else channel.message_encoding
                    start_ns = message.log_time if start_ns is None else min(start_ns, message.log_time)
                    end_ns = message.log_time if end_ns is None else max(end_ns, message.log_time)
                    if channel.topic == ch.EVENTS:
                        log = self._decode(schema, channel.message_encoding, message.data)
                        events.append((log.timestamp.ToNanoseconds() * 1e-9, log.name, log.message))
            except McapError:
                if self.complete:
                    raise
        return RecordingInfo(
            path=self.path,
            complete=self.complete,
            start_s=start_ns * 1e-9 if start_ns is not None else None,
            end_s=end_ns * 1e-9 if end_ns is not None else None,
            channels=[ChannelInfo(t, schemas[t], counts[t]) for t in sorted(counts)],
            events=sorted(events),
            metadata=self.metadata(),
        )
