"""A stand-in 3D view (test peer, not product code): a websocket client that speaks enough of
viser's protocol to be a viewer, and records what it receives.

It connects (through the server's `/viewer/ws` relay or straight to viser), tells viser its
camera (viser calls a new client's connect callbacks only once it knows its camera), and then
reads every message: arrival time, size, and which scene nodes each carries. viser's wire format
(viser/infra/_infra.py `_message_producer`): 8 bytes decompressed size, 8 bytes compressed size, a
zstd-compressed msgpack `{"messages": [...]}`, then the raw binary buffers.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time

import msgspec
import viser
import websockets
import zstandard


@dataclasses.dataclass(frozen=True)
class Received:
    t_s: float  # time.monotonic() at arrival
    nbytes: int
    kinds: tuple[str, ...]  # e.g. "PointCloudMessage:/live", "GaussianSplatsMessage:/scene/splats"
    splat_counts: tuple[int, ...] = ()  # Gaussians in each GaussianSplatsMessage of the frame
    visibility: tuple[tuple[str, bool], ...] = ()  # (node, visible) of each SetSceneNodeVisibilityMessage


BYTES_PER_GAUSSIAN = 32  # viser's packed splat: 8 uint32


def decode(frame: bytes) -> tuple[list[dict], tuple[int, ...]]:
    """The messages in one viser frame (binary buffers as placeholders) and the buffers' lengths."""
    inner_size = int.from_bytes(frame[:8], "little")
    compressed_size = int.from_bytes(frame[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(frame[16:16 + compressed_size], max_output_size=inner_size))
    return inner["messages"], tuple(inner["binaryBufferLengths"])


def splat_counts(messages: list[dict], buffer_lengths: tuple[int, ...]) -> tuple[int, ...]:
    """Gaussians in each GaussianSplatsMessage (its buffer placeholder names the buffer)."""
    return tuple(buffer_lengths[m["props"]["buffer"]["__binary_index"]] // BYTES_PER_GAUSSIAN
                 for m in messages if m["type"] == "GaussianSplatsMessage")


def kinds_of(messages: list[dict]) -> tuple[str, ...]:
    """The message types (and node names), e.g. "GaussianSplatsMessage:/scene/splats"."""
    return tuple(f"{m['type']}:{m.get('name', '')}" for m in messages)


def storage_answer(request: dict) -> bytes:
    """The browser's answer to a localStorage read (the server's "has the view got this yet")."""
    return msgspec.msgpack.encode({"type": "LocalStorageGetItemResponseMessage", "value": None, "error": None,
                                   "request_uuid": request["request_uuid"]})


def camera_message() -> bytes:
    """A ViewerCameraMessage, as the browser sends it once it has a canvas."""
    return msgspec.msgpack.encode({
        "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [-1.7, -1.7, 1.3], "fov": 1.0,
        "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 800, "look_at": [0.0, 0.0, 0.0],
        "up_direction": [0.0, 0.0, 1.0],
    })


async def watch(url: str, seconds: float, origin: str | None = None, on_open=None,
                answer_delay_s: float = 0.0, gate=None) -> list[Received]:
    """Be a 3D view at `url` for `seconds`; every frame received, in order. `on_open` (an async
    callable) runs once connected, while frames keep being read. `answer_delay_s`: how long its
    answers to localStorage reads take (as behind a slow link), frames still read meanwhile.
    `gate`: straight to viser's own port (`url`), on a socket its `RelayGate` admits as the relay's."""
    got: list[Received] = []
    sock = own_port = None
    if gate is not None:
        sock, own_port = await gate.open_socket(int(url.rsplit(":", 1)[1]))
    # As a browser: it offers permessage-deflate (which the server accepts) and never pings.
    async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, sock=sock,
                                  origin=origin, compression="deflate", ping_interval=None) as ws:
        await ws.send(camera_message())
        answers: list[asyncio.Task] = []

        async def answer_later(answer: bytes) -> None:
            await asyncio.sleep(answer_delay_s)
            await ws.send(answer)
        task = asyncio.create_task(on_open()) if on_open is not None else None
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                frame = await asyncio.wait_for(ws.recv(), left)
            except (TimeoutError, websockets.ConnectionClosed):  # the time is up, or the server went away
                break
            messages, buffer_lengths = decode(frame)
            visibility = tuple((m["name"], bool(m["visible"])) for m in messages if m["type"] == "SetSceneNodeVisibilityMessage")
            got.append(Received(time.monotonic(), len(frame), kinds_of(messages), splat_counts(messages, buffer_lengths),
                                visibility))
            for request in (m for m in messages if m["type"] == "LocalStorageGetItemRequestMessage"):
                answers.append(asyncio.create_task(answer_later(storage_answer(request))))
        if task is not None:
            await task
        for answer in answers:
            answer.cancel()
    if gate is not None:
        gate.release(own_port)
    return got
