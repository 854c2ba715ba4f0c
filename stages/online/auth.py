"""The API token that guards the service's write endpoints (``POST /labels``, ``POST /experiences``).

Reads the token from the environment: ``CAML_API_TOKEN`` (the token) or ``CAML_API_TOKEN_FILE`` (a
file holding it, e.g. a mounted secret); never from the command line, where ``ps`` and shell
history would show it. Writes nothing. ``caml serve`` bound to a non-loopback address refuses to
start without one; on loopback the write endpoints stay open unless a token is configured.
"""
from __future__ import annotations

import hmac
import ipaddress
import os
import socket
from pathlib import Path

TOKEN_ENV = "CAML_API_TOKEN"
TOKEN_FILE_ENV = "CAML_API_TOKEN_FILE"
MIN_TOKEN_CHARS = 16           # e.g. `python -c "import secrets; print(secrets.token_urlsafe(32))"`
# methods that only read; every other request needs the token, except the read-only POST /assess
READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
OPEN_POSTS = frozenset({"/assess"})


class TokenError(ValueError):
    """No usable token where one is needed, or a configured one is unreadable (names the source)."""


def load_token(environ: dict | None = None) -> str | None:
    """The configured token, or None when neither variable is set; a TokenError names a bad source."""
    env = os.environ if environ is None else environ
    value, file = env.get(TOKEN_ENV), env.get(TOKEN_FILE_ENV)
    if value is not None and file is not None:
        raise TokenError(f"both {TOKEN_ENV} and {TOKEN_FILE_ENV} are set: set one")
    source = TOKEN_ENV
    if file is not None:
        source = f"{TOKEN_FILE_ENV}={file}"
        try:
            value = Path(file).read_text()
        except OSError as exc:
            raise TokenError(f"{source}: cannot read the token file ({exc.strerror or type(exc).__name__})") from None
    if value is None:
        return None
    value = value.strip()      # a file's trailing newline is not part of the token
    if len(value) < MIN_TOKEN_CHARS or any(c.isspace() for c in value):
        raise TokenError(f"{source}: the token must be at least {MIN_TOKEN_CHARS} characters with no spaces "
                         f"(got {len(value)})")
    return value


def is_loopback(host: str) -> bool:
    """True when every address ``host`` resolves to is a loopback one (127.0.0.0/8, ::1). A wildcard
    ("0.0.0.0", "::"), any other address and a name that does not resolve are not loopback."""
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except (socket.gaierror, UnicodeError):
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0].split("%")[0]).is_loopback for i in infos)


def check_bind(host: str, token: str | None) -> None:
    """Refuse (TokenError) to bind a non-loopback ``host`` without a token."""
    if token is None and not is_loopback(host):
        raise TokenError(f"--host {host} is not a loopback address: the write endpoints would be open to the "
                         f"network; set {TOKEN_ENV} or {TOKEN_FILE_ENV} (a file holding the token), or bind 127.0.0.1")


def needs_token(method: str, path: str) -> bool:
    """Whether a request changes what the service believes (every non-read request but POST /assess)."""
    return method.upper() not in READ_METHODS and not (method.upper() == "POST" and path in OPEN_POSTS)


def authorized(header: str | None, token: str) -> bool:
    """``Authorization: Bearer <token>``, compared in constant time."""
    scheme, _, given = (header or "").partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(), token.encode())
