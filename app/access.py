"""Who may use the lab: a token as Jupyter does it, and Host and Origin checks on every request.

Binding 127.0.0.1 does not make the lab "this machine only": every page the user's
browser opens can open a websocket to 127.0.0.1, and a websocket that takes any
Origin and no credential lets that page start processes here. So:

- a random token (or `--token`, or `PROTOGE_LAB_TOKEN`) is printed in the lab's URL;
  opening `/?token=...` swaps it for an HttpOnly, SameSite=Strict cookie and a page that
  reloads `/`, and every other request, the websocket handshake included, must carry it;
- the websocket handshake must come from the lab's own page: its Origin must be
  `http://` plus the Host it was sent to (another site's page sends its own origin);
- on loopback, the Host header must name loopback (`127.0.0.1`, `localhost`, `[::1]`),
  which stops DNS rebinding (a hostile name that resolves to 127.0.0.1).

Mechanism: viser serves its page and its websocket from one `websockets` server and
offers no hook of its own; websockets' `process_request` runs for every request
before the handshake. `guarded_viser` wraps the one that viser passes, for the
server being built only (viser enters `serve` before `ViserServer()` returns), so
viser itself stays unpatched. The token is compared in constant time. viser's own banner,
which names the URL without the token, is kept off stdout while the server starts.
"""

from __future__ import annotations

import contextlib
import hmac
import http
import io
import re
import secrets
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from websockets.datastructures import Headers
from websockets.http11 import Request, Response

LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})
#: What a token may hold: it travels in a URL query and a cookie unescaped.
TOKEN_PATTERN = re.compile(r"[A-Za-z0-9_-]{16,}")
TOKEN_ENV = "PROTOGE_LAB_TOKEN"
_PATCH_LOCK = threading.Lock()


def new_token() -> str:
    return secrets.token_urlsafe(24)


@dataclass
class AccessPolicy:
    """What a request must show. `token=None` is `--no-token` (loopback only)."""

    token: str | None
    loopback: bool
    port: int = 0
    """The bound port, set once the server runs (cookies are shared across ports)."""

    @property
    def cookie_name(self) -> str:
        return f"protoge-lab-token-{self.port}"

    def check(self, request: Request) -> Response | None:
        """None lets the request through; otherwise the refusal to send."""
        hosts, origins = request.headers.get_all("Host"), request.headers.get_all("Origin")
        if len(hosts) > 1 or len(origins) > 1:  # no browser sends two; a proxy trick might
            return _refuse(http.HTTPStatus.BAD_REQUEST, "more than one Host or Origin header")
        host = hosts[0] if hosts else ""
        if self.loopback and _hostname(host) not in LOOPBACK_HOSTS:
            return _refuse(http.HTTPStatus.FORBIDDEN, f"Host {host!r} is not this lab's (loopback only)")
        upgrade = {v.strip().lower() for h in request.headers.get_all("Upgrade") for v in h.split(",")}
        if "websocket" in upgrade:  # websockets accepts a list here; so must the check
            origin = origins[0] if origins else None
            if origin not in (f"http://{host}", f"https://{host}"):
                return _refuse(http.HTTPStatus.FORBIDDEN, f"websocket from origin {origin!r} refused")
            if not self._has_cookie(request):
                return _refuse(http.HTTPStatus.FORBIDDEN, "websocket without the lab's token refused")
            return None
        if self.token is None:
            return None
        offered = parse_qs(urlsplit(request.path).query).get("token", [""])[0]
        if offered and hmac.compare_digest(offered.encode(), self.token.encode()):
            # A page, not a 303: a redirect would stay part of a cross-site navigation (a link
            # in a chat or a mail), and the SameSite=Strict cookie would not come along. The
            # page's own reload of `/` is same-site, so the cookie does.
            body = (
                b'<!doctype html><meta charset="utf-8"><title>ProtoGE Lab</title>'
                b'<meta http-equiv="refresh" content="0; url=/"><a href="/">Open the lab</a>'
            )
            headers = Headers()
            headers["Set-Cookie"] = (
                f"{self.cookie_name}={self.token}; Path=/; HttpOnly; SameSite=Strict; Max-Age=2592000"
            )
            headers["Content-Type"] = "text/html; charset=utf-8"
            headers["Cache-Control"] = "no-store"
            headers["Referrer-Policy"] = "no-referrer"
            headers["Content-Length"] = str(len(body))
            return Response(http.HTTPStatus.OK, "OK", headers, body)
        if self._has_cookie(request):
            return None
        return _refuse(
            http.HTTPStatus.FORBIDDEN,
            "ProtoGE Lab needs its token: open the URL that `protoge lab` printed (it ends in ?token=...)",
        )

    def _has_cookie(self, request: Request) -> bool:
        if self.token is None:
            return True
        for header in request.headers.get_all("Cookie"):
            for part in header.split(";"):
                name, _, value = part.strip().partition("=")
                if name == self.cookie_name and hmac.compare_digest(value.encode(), self.token.encode()):
                    return True
        return False


#: A Host header as browsers send it: a name or IPv4 address, or a bracketed IPv6 one, and
#: an optional port. Anything else ("127.0.0.1:80@evil.com") names no host of ours.
_HOST = re.compile(r"^(?:\[(?P<v6>[0-9a-f:.]+)\]|(?P<name>[a-z0-9.-]+))(?::\d{1,5})?$")


def _hostname(host_header: str) -> str | None:
    m = _HOST.match(host_header.strip().lower())
    return None if m is None else m.group("v6") or m.group("name")


def _refuse(status: http.HTTPStatus, why: str) -> Response:
    body = f"{status.value} {status.phrase}: {why}\n".encode()
    headers = Headers()
    headers["Content-Type"] = "text/plain; charset=utf-8"
    headers["Content-Length"] = str(len(body))
    return Response(status.value, status.phrase, headers, body)


@contextlib.contextmanager
def guarded_viser(policy: AccessPolicy) -> Iterator[None]:
    """While a `viser.ViserServer` is built inside this block, its server checks `policy` first."""
    import websockets.asyncio.server as ws_server

    original = ws_server.serve

    def serve(handler, *args, process_request=None, **kwargs):
        def guarded(connection, request: Request):
            refused = policy.check(request)
            if refused is not None:
                return refused
            return process_request(connection, request) if process_request is not None else None

        return original(handler, *args, process_request=guarded, **kwargs)

    with _PATCH_LOCK:
        ws_server.serve = serve
        try:
            # viser prints its URL without the token: a user who opened that one would only
            # be refused. The lab prints the URL to open itself.
            with contextlib.redirect_stdout(io.StringIO()):
                yield
        finally:
            ws_server.serve = original
