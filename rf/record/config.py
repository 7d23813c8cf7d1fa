"""`record:` section of the app config: what a session recording keeps and how it is written."""

from __future__ import annotations

import pathlib

from pydantic import BaseModel, ConfigDict, Field


class RecordConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    dir: pathlib.Path | None = Field(
        None, description="folder of the recordings (relative: to the config's folder); null: ./recordings"
    )
    on_start: bool = Field(False, description="record from the moment the server starts (`rf serve --record DIR`)")
    image_every_n: int = Field(1, ge=1, le=1000, description="keep every n-th depth/colour frame")
    cloud_every_n: int = Field(10, ge=1, le=10_000, description="keep every n-th fused live cloud")
    jpeg_quality: int = Field(85, ge=10, le=100, description="colour frames as JPEG of this quality")
    frame_queue: int = Field(
        8, ge=1, le=1000, description="frames (images, clouds) waiting for the writer; more are dropped and counted"
    )
    foxglove_port: int | None = Field(
        None, ge=0, le=65535,
        description="serve the same channels live to Foxglove at ws://HOST:PORT/api/v1/foxglove (the server's "
        "address, Origin, Host and token rules); the value is foxglove-sdk's own loopback port behind it, 0: one "
        "browsers refuse to connect to (the SDK checks no Origin); null: off",
    )
    chunk_size_bytes: int = Field(1 << 20, ge=4096, le=1 << 28, description="MCAP chunk size before compression")
    flush_interval_s: float = Field(
        0.5, gt=0.0, le=60.0, description="the open chunk is closed and flushed this often, however far behind the writer is: "
        "a crash loses this plus one message's write (measured: the recorder's stats and the file's `recorder` metadata)"
    )
