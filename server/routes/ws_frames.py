"""Reading a client's websocket frame as one JSON text message, whatever the client sends.

A hostile or broken client may send binary frames, megabytes of text, JSON nested 100k deep (the
parser's recursion limit) or 5000-digit integers (Python's int-conversion limit): each becomes a
`BadFrame` naming the problem, which the routes answer with an error message — never a traceback
or a 1011 close.
"""

from __future__ import annotations

import json

from starlette.websockets import WebSocket, WebSocketDisconnect

MAX_TEXT_CHARS = 4096  # a client message of these routes is ~150 characters


class BadFrame(ValueError):
    """A frame that is not one JSON text message of at most `MAX_TEXT_CHARS`."""


async def receive_text(websocket: WebSocket) -> str:
    """The next text frame; `BadFrame` for a binary one, `WebSocketDisconnect` when it closes."""
    message = await websocket.receive()
    if message["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(message.get("code", 1000), message.get("reason"))
    text = message.get("text")
    if text is None:
        raise BadFrame("binary frames are not accepted: send JSON text")
    return text


def parse_json(text: str, max_chars: int = MAX_TEXT_CHARS) -> object:
    """`text` parsed; `BadFrame` if it is too long, too deep, holds a too-long integer, or is not JSON."""
    if len(text) > max_chars:
        raise BadFrame(f"message too long: {len(text)} characters (at most {max_chars})")
    try:
        return json.loads(text)
    except RecursionError:
        raise BadFrame("not JSON this server reads: nested too deeply") from None
    except json.JSONDecodeError as exc:
        raise BadFrame(f"not JSON: {exc.msg}") from None
    except ValueError as exc:  # e.g. an integer beyond Python's 4300-digit conversion limit
        raise BadFrame(f"not JSON this server reads: {exc}") from None
