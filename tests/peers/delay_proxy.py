"""A TCP proxy that delays every byte by a fixed time each way (test peer, not product code).

The kernels here have no `netem` qdisc, so the round-trip time of a remote link is added here:
`one_way_s` each direction (25 ms each: a 50 ms round trip). Like a real path, the delay line holds
at most what the path carries in flight (`max_in_flight_bytes`); beyond that the proxy stops
reading, so the sender meets backpressure instead of an unbounded buffer. The rate limit itself
is the kernel's (`tc` on the loopback of a private network namespace, see bench_remote_link.py).
"""

from __future__ import annotations

import asyncio
import collections


class DelayProxy:
    def __init__(self, address: str, listen_port: int, target_port: int, one_way_s: float,
                 max_in_flight_bytes: int = 256 * 1024) -> None:
        """Listen on `address`:`listen_port`; reach the server at 127.0.0.1:`target_port` from
        `address`, so the server sees the far end's address, not loopback."""
        self.address, self.listen_port, self.target_port = address, listen_port, target_port
        self.one_way_s, self.max_in_flight_bytes = one_way_s, max_in_flight_bytes
        self._server: asyncio.Server | None = None

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._connection, self.address, self.listen_port)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()

    async def _connection(self, client_reader, client_writer) -> None:
        try:
            server_reader, server_writer = await asyncio.open_connection("127.0.0.1", self.target_port,
                                                                         local_addr=(self.address, 0))
        except OSError:
            client_writer.close()
            return
        try:
            await asyncio.gather(self._pipe(client_reader, server_writer), self._pipe(server_reader, client_writer),
                                 return_exceptions=True)
        except asyncio.CancelledError:  # the event loop ends with connections still open
            client_writer.close()
            server_writer.close()

    async def _pipe(self, reader, writer) -> None:
        loop = asyncio.get_running_loop()
        line: collections.deque[tuple[float, bytes]] = collections.deque()
        in_flight = 0
        arrived, room = asyncio.Event(), asyncio.Event()
        room.set()
        done = False

        async def feed() -> None:
            nonlocal in_flight, done
            try:
                while data := await reader.read(65536):
                    line.append((loop.time() + self.one_way_s, data))
                    in_flight += len(data)
                    arrived.set()
                    if in_flight >= self.max_in_flight_bytes:
                        room.clear()
                        await room.wait()
            except (ConnectionError, OSError):
                pass
            done = True
            arrived.set()

        async def deliver() -> None:
            nonlocal in_flight
            try:
                while True:
                    if not line:
                        if done:
                            break
                        arrived.clear()
                        await arrived.wait()
                        continue
                    due_s, data = line.popleft()
                    await asyncio.sleep(max(0.0, due_s - loop.time()))
                    writer.write(data)
                    await writer.drain()
                    in_flight -= len(data)
                    if in_flight < self.max_in_flight_bytes:
                        room.set()
            except (ConnectionError, OSError):
                pass
            finally:
                writer.close()

        await asyncio.gather(feed(), deliver())
