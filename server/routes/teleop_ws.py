"""/api/v1/teleop: joystick stream in (≤ 60 Hz, acked by seq), telemetry stream out.

Client → server (JSON):
  {"type": "acquire", "holder": "console"}                      → {"type": "lease", ...} | error
  {"type": "joy", "seq", "client_time_ms", "linear", "angular", "deadman"}  → {"type": "ack", ...}
  {"type": "release" | "stop" | "estop" | "ping", "seq"?, "client_time_ms"?}
  {"type": "estop_reset"}                                       → {"type": "estop_reset", "ok", "error"?}
Server → client: {"type": "state", ...} at `server.state_rate_hz`; {"type": "error", ...}.

An e-stop reset is the driver's: while a lease is held only the socket holding it may reset (any
token-holding socket when none is), and after it the arbiter refuses this socket's joystick input
until a released deadman (or a centred stick) arrives: nothing moves until the driver presses again.

Where a token is set (`?token=`, the cookie or a Bearer header), a socket without it may send stop
and e-stop and nothing else, and gets no telemetry (with `server.open_viewing`: the telemetry, and
still no driving). The connection holds at most one lease; when it closes, the lease is released
and the robot stopped.

Several robots: `?robot=NAME` (or the path /api/v1/robots/NAME/teleop) picks the robot this socket
drives and whose telemetry it gets (default: the default robot); one lease per robot, so two
sockets may drive two robots at once. An unknown name is answered with an error message and the
close code 4404.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time

import pydantic
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from starlette.websockets import WebSocketState

from rf.robot import CommandRejected, EStopLatched, LeaseError, LinkUnavailable, NotRearmed
from server.audit import client_of, record
from server.auth import websocket_authorised
from server.fleet import UnknownRobot
from server.models import AcquireMessage, JoystickMessage, SimpleMessage
from server.routes.ws_frames import BadFrame, parse_json, receive_text
from server.runtime import Runtime
from server.state import SharedState

log = logging.getLogger(__name__)
router = APIRouter()
SEND_TIMEOUT_S = 5.0  # a console that does not read for this long is disconnected (and its robot stopped)


def _echo(client_time_ms: float | None) -> float | None:
    """The client's stamp sent back for its round-trip measurement; a non-finite one as null
    (a NaN is not JSON, and the browser could not parse the reply)."""
    return client_time_ms if client_time_ms is not None and math.isfinite(client_time_ms) else None


class SlowConsole(Exception):
    """The client stopped reading: its send buffer stayed full past `SEND_TIMEOUT_S`."""
_MESSAGES = {"joy": JoystickMessage, "acquire": AcquireMessage}
REFUSALS = (CommandRejected, EStopLatched, LeaseError, LinkUnavailable, NotRearmed)


def _first_error(exc: pydantic.ValidationError) -> str:
    item = exc.errors()[0]
    where = ".".join(str(p) for p in item["loc"])
    return f"{where}: {item['msg']}" if where else item["msg"]


class TransitDelay:
    """How much later than usual a client's message arrived, from its `client_time_ms` stamps.

    The two clocks are unrelated, so the offset `received − sent` is learnt as its running minimum
    (the least-delayed message so far), allowed to creep up by `creep` (1 ms per s) so that a
    client clock running slow never makes fresh messages look old. A message's delay is its offset
    above that minimum: a burst that sat in a stalled Wi-Fi link arrives with a large one.
    """

    def __init__(self, creep: float = 1e-3) -> None:
        self._creep = creep
        self._min_offset_ms: float | None = None
        self._last_received_s = 0.0

    def delay_ms(self, client_time_ms: float, received_s: float) -> float:
        """received_s: server perf_counter seconds; client_time_ms: the client's own clock, ms.

        Raises ValueError for a non-finite stamp and learns nothing from it: a NaN minimum would
        make every later delay NaN, and NaN > limit is never true (the check would be off for good).
        """
        if not (math.isfinite(client_time_ms) and math.isfinite(received_s)):
            raise ValueError(f"client_time_ms must be a finite number of milliseconds, not {client_time_ms!r}")
        offset_ms = received_s * 1e3 - client_time_ms
        if self._min_offset_ms is None:
            self._min_offset_ms = offset_ms
        else:
            crept_ms = self._min_offset_ms + (received_s - self._last_received_s) * 1e3 * self._creep
            self._min_offset_ms = min(crept_ms, offset_ms)
        self._last_received_s = received_s
        return offset_ms - self._min_offset_ms


class _Session:
    def __init__(self, websocket: WebSocket, runtime: Runtime, shared: SharedState) -> None:
        self.ws = websocket
        self.runtime = runtime
        self.shared = shared
        self.lease_id: str | None = None
        self.holder: str | None = None  # the label this connection asked the lease for
        self._driving = False  # the last accepted input moved the robot (audited on each change)
        self.authorised = websocket_authorised(websocket)
        self.may_view = self.authorised or websocket.app.state.open_viewing
        self._send_lock = asyncio.Lock()
        self._transit = TransitDelay()
        self.closed_by_server = False  # the state stream closed the socket (set before it closes)

    async def send(self, message: dict) -> None:
        text = json.dumps(message, allow_nan=False)  # a NaN is not JSON: fail here, not in the browser
        async with self._send_lock:
            try:
                await asyncio.wait_for(self.ws.send_text(text), timeout=SEND_TIMEOUT_S)
            except TimeoutError:
                raise SlowConsole() from None

    async def state_loop(self) -> None:
        period_s = 1.0 / self.runtime.config.server.state_rate_hz
        try:
            while True:
                state = {**self.shared.latest(), "type": "state",
                         "you_hold_lease": self.runtime.arbiter.holds_lease(self.lease_id)}
                await self.send(state)
                await asyncio.sleep(period_s)
        except (WebSocketDisconnect, RuntimeError, asyncio.CancelledError):
            return  # the connection is gone; the receive loop cleans up
        except SlowConsole:
            log.warning("a console stopped reading its telemetry for %.0f s: disconnected", SEND_TIMEOUT_S)
            self.closed_by_server = True
            await self.ws.close(code=1008, reason="not reading")
        except Exception:
            log.exception("telemetry stream to a console failed")
            self.closed_by_server = True
            await self.ws.close(code=1011, reason="telemetry failed")

    def _drive_allowed(self) -> str | None:
        return None if self.authorised else "a valid ?token= is required to drive from this address"

    async def handle(self, text: str, received_s: float) -> None:
        arbiter = self.runtime.arbiter
        try:
            raw = parse_json(text)
        except BadFrame as exc:
            await self.send({"type": "error", "error": str(exc)})
            return
        kind = raw.get("type") if isinstance(raw, dict) else None
        # Stopping is never refused over a malformed field, and its zero (which may block on a slow
        # link) is sent off the event loop so other consoles' messages keep flowing.
        if kind == "stop":
            await asyncio.to_thread(arbiter.stop)
            record(self.ws, "stop", self.holder)
            return
        if kind == "estop":
            await asyncio.to_thread(arbiter.estop, "console e-stop", self.sender, arbiter.holds_lease(self.lease_id))
            record(self.ws, "estop", self._own_lease_label(), reason="console e-stop",
                   lease_holder=arbiter.lease_holder)
            return
        if not self.may_view:
            refusal = "a valid token is required: without it this socket takes stop and e-stop only"
            # A reset is answered in its own shape (contract of the console's and the headset's reset).
            await self.send({"type": "estop_reset", "ok": False, "error": refusal} if kind == "estop_reset"
                            else {"type": "error", "error": refusal})
            return
        model = _MESSAGES.get(kind, SimpleMessage)
        try:
            message = model.model_validate(raw)
        except pydantic.ValidationError as exc:
            await self.send({"type": "error", "seq": raw.get("seq") if isinstance(raw, dict) else None,
                             "error": _first_error(exc)})
            return
        if isinstance(message, JoystickMessage):
            reply = {"type": "ack", "seq": message.seq, "client_time_ms": _echo(message.client_time_ms), "ok": True}
            refusal = self._drive_allowed()
            # Input held up in transit longer than the watchdog is stale however fresh it arrives.
            try:
                delay_ms = self._transit.delay_ms(message.client_time_ms, received_s)
            except ValueError as exc:  # the schema refuses NaN already; this layer must not rely on it
                refusal = refusal or str(exc)
            else:
                if refusal is None and delay_ms > arbiter.config.watchdog_s * 1e3:
                    refusal = f"input arrived {delay_ms:.0f} ms late (beyond the {arbiter.config.watchdog_s * 1e3:.0f} ms watchdog): ignored"
            if refusal is None:
                try:
                    arbiter.set_joystick(self.lease_id, message.linear, message.angular, message.deadman,
                                         seq=message.seq, received_s=received_s)
                except REFUSALS as exc:
                    refusal = str(exc)
            if refusal is not None:
                reply.update(ok=False, error=refusal)
            self._audit_motion(refusal is None and message.deadman and (message.linear != 0 or message.angular != 0))
            await self.send(reply)
        elif isinstance(message, AcquireMessage):
            refusal = self._drive_allowed()
            if refusal is None and arbiter.holds_lease(self.lease_id):  # a repeated ask: already ours
                arbiter.touch_lease(self.lease_id)
                await self.send({"type": "lease", "holder": message.holder, "ok": True,
                                 "timeout_s": arbiter.config.lease_timeout_s, "lease_id": self.lease_id})
                return
            if refusal is None:
                try:
                    lease = arbiter.acquire_lease(message.holder)
                    self.lease_id, self.holder = lease.lease_id, lease.holder
                    record(self.ws, "lease.acquire", lease.holder)
                    await self.send({"type": "lease", "holder": lease.holder, "ok": True,
                                     "timeout_s": arbiter.config.lease_timeout_s,
                                     "lease_id": lease.lease_id})  # the page's study actions and e-stop name it
                    return
                except LeaseError as exc:
                    refusal = str(exc)
            record(self.ws, "lease.acquire", message.holder, f"refused: {refusal}")
            await self.send({"type": "lease", "ok": False, "error": refusal})
        elif message.type == "estop_reset":
            await self.send(await self._reset_estop())
        elif message.type == "release":
            if self.lease_id is not None:
                await asyncio.to_thread(arbiter.release_lease, self.lease_id)  # its zero may block on the link
                self._audit_motion(False)
                record(self.ws, "lease.release", self.holder)
            self.lease_id = None
            await self.send({"type": "lease", "ok": False, "released": True})
        else:  # ping: the round-trip probe that works without a lease
            await self.send({"type": "pong", "seq": message.seq, "client_time_ms": _echo(message.client_time_ms)})

    @property
    def sender(self) -> str:
        """Who this socket is, for the e-stop's record of presses."""
        label = self._own_lease_label()
        return f"teleop {client_of(self.ws)}" + (f" {label}" if label else "")

    def _own_lease_label(self) -> str | None:
        """This socket's lease label while it holds the lease (audit credit), else None."""
        return self.holder if self.runtime.arbiter.holds_lease(self.lease_id) else None

    async def _reset_estop(self) -> dict:
        arbiter = self.runtime.arbiter
        refusal = None if self.authorised else "a valid ?token= is required to reset the e-stop"
        credit = self._own_lease_label()
        if refusal is None:
            try:
                await asyncio.to_thread(arbiter.reset_estop, self.lease_id, self.sender)
            except LeaseError as exc:
                refusal = f"{exc}: only the driver may reset the e-stop"
        record(self.ws, "estop.reset", credit, "ok" if refusal is None else f"refused: {refusal}")
        if refusal is not None:
            return {"type": "estop_reset", "ok": False, "error": refusal}
        return {"type": "estop_reset", "ok": True}

    def _audit_motion(self, moving: bool) -> None:
        """Audit the edges of console driving (start, stop), not each of its 30 messages a second."""
        if moving != self._driving:
            self._driving = moving
            record(self.ws, "drive.start" if moving else "drive.stop", self.holder)

    def close(self) -> None:
        self.runtime.arbiter.client_gone(self.lease_id)
        if self.lease_id is not None:
            self._audit_motion(False)
            record(self.ws, "lease.release", self.holder, "client gone")
        self.lease_id = None


@router.websocket("/api/v1/teleop")
@router.websocket("/api/v1/robots/{robot}/teleop")
async def teleop(websocket: WebSocket) -> None:
    await websocket.accept()
    name = websocket.path_params.get("robot") or websocket.query_params.get("robot")
    fleet = websocket.app.state.fleet
    try:
        runtime = fleet.default if name is None else fleet.get(name)
    except UnknownRobot as exc:
        message = str(exc)
        await websocket.send_text(json.dumps({"type": "error", "error": message}))
        await websocket.close(code=4404, reason=message[:120])
        return
    session = _Session(websocket, runtime, websocket.app.state.shared_states[runtime.name])
    # Telemetry (the robot's pose, its camera's frame stats, the study) is viewing: token or open viewing.
    state_task = asyncio.create_task(session.state_loop()) if session.may_view else None
    # The close frame the server ends the connection with, when it is the one ending it on an open socket.
    ending: tuple[int, str] | None = None
    try:
        while True:
            try:
                text = await receive_text(websocket)
            except BadFrame as exc:
                await session.send({"type": "error", "error": str(exc)})
                continue
            await session.handle(text, time.perf_counter())
    except WebSocketDisconnect:
        pass
    except SlowConsole:  # a reply's send timed out: as the state stream does, say why
        log.warning("a console stopped reading its replies for %.0f s: disconnected", SEND_TIMEOUT_S)
        ending = (1008, "not reading")
    except RuntimeError:
        # Not a failure: the state stream closed it (a console that stopped reading), or the client
        # went away between two receives (starlette then raises its WebSocketDisconnected, a RuntimeError).
        gone = WebSocketState.DISCONNECTED in (websocket.client_state, websocket.application_state)
        if not (session.closed_by_server or gone):
            log.exception("teleop websocket failed")
            ending = (1011, "server error")
    except Exception:
        log.exception("teleop websocket failed")
        ending = (1011, "server error")
    finally:
        await asyncio.to_thread(session.close)  # zero and release before anything else
        if state_task is not None:
            state_task.cancel()
    if ending is not None:  # tell the console the server gave up on it, rather than leave it waiting
        with contextlib.suppress(Exception):
            await websocket.close(code=ending[0], reason=ending[1])
