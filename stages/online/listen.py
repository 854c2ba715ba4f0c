"""The listening socket of a multi-worker ``caml serve``.

uvicorn's ``--workers N`` supervisor binds its socket with ``proto`` 0 (uvicorn 0.54, issue
Kludex/uvicorn#3149); the sockets it accepts inherit that, and asyncio only sets TCP_NODELAY on a
socket that reports IPPROTO_TCP. Nagle's algorithm then holds each keep-alive response until the
client's delayed ACK (a scratch check: /health 44 ms with 2 workers against 1.4 ms with one; in
``benchmarks.online``'s table a lone client took 72 ms with 2 workers against 29 ms with one before,
56 against 50 after). A listener made with ``proto=IPPROTO_TCP`` fixes every worker.
"""
from __future__ import annotations

import socket


def tcp_listener(host: str, port: int) -> socket.socket:
    """A bound TCP socket (not yet listening) that the worker processes inherit; its accepted
    connections report IPPROTO_TCP, so asyncio turns Nagle off on each."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
    sock.set_inheritable(True)
    return sock


def serve_workers(app: str, host: str, port: int, workers: int, **config) -> None:
    """``uvicorn.run(app, workers=workers, ...)`` with :func:`tcp_listener`'s socket when there are
    several workers (one worker: uvicorn builds its own listener, which is already IPPROTO_TCP)."""
    import uvicorn
    from uvicorn.supervisors import Multiprocess

    if workers <= 1:
        uvicorn.run(app, host=host, port=port, workers=1, **config)
        return
    cfg = uvicorn.Config(app, host=host, port=port, workers=workers, **config)
    Multiprocess(cfg, sockets=[tcp_listener(host, port)]).run()
