"""The multi-worker listener: connections asyncio accepts from it have Nagle's algorithm off."""
from __future__ import annotations

import asyncio
import socket

import pytest

from stages.online.listen import tcp_listener


def _nodelay_of_accepted(listener: socket.socket) -> int:
    """TCP_NODELAY of the socket an asyncio server accepts from ``listener`` (as a uvicorn worker does)."""
    seen: list[int] = []

    class Probe(asyncio.Protocol):
        def connection_made(self, transport):
            seen.append(transport.get_extra_info("socket").getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
            transport.close()

    async def main() -> None:
        server = await asyncio.get_running_loop().create_server(Probe, sock=listener)
        port = listener.getsockname()[1]
        _, writer = await asyncio.open_connection("127.0.0.1", port)
        for _ in range(200):
            if seen:
                break
            await asyncio.sleep(0.01)
        writer.close()
        server.close()
        await server.wait_closed()

    asyncio.run(main())
    assert seen, "the server accepted no connection"
    return seen[0]


def test_accepted_connections_have_nodelay():
    assert _nodelay_of_accepted(tcp_listener("127.0.0.1", 0)) != 0


def test_a_proto_0_listener_does_not():
    """The case the listener exists for (uvicorn's own multi-worker socket): without IPPROTO_TCP,
    asyncio leaves Nagle on. If asyncio ever changes this, the listener is no longer needed."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    assert _nodelay_of_accepted(sock) == 0


def test_a_taken_port_is_a_clear_error():
    taken = tcp_listener("127.0.0.1", 0)
    taken.listen()
    with pytest.raises(OSError, match=r"cannot listen on 127\.0\.0\.1:\d+"):
        tcp_listener("127.0.0.1", taken.getsockname()[1])
    taken.close()
