"""What a browser needs told: which hosts this is, which origins may write, what may run.

- **Host check.** A request whose ``Host`` header is not an allowed host gets 400: a web page
  on another domain that resolves to this machine (DNS rebinding) cannot reach the API. By
  default the allowed hosts are the bound address, ``localhost``, ``127.0.0.1`` and ``::1``
  (``MAHF_ALLOWED_HOSTS`` for a served name; ``["*"]`` for any).
- **Cross-origin writes.** A ``POST``, ``PUT``, ``PATCH`` or ``DELETE`` whose ``Origin`` is
  neither the request's own (scheme-less host and port equal to ``Host``) nor one of
  ``MAHF_CORS_ORIGINS`` gets 403, before its body is read: a page elsewhere cannot submit
  jobs with a simple form post. CORS itself is off unless origins are configured.
- **Headers on every answer:** ``X-Content-Type-Options: nosniff``, ``X-Frame-Options: DENY``,
  ``Referrer-Policy: no-referrer`` and a Content-Security-Policy: the page runs only its own
  scripts (and its import map, by hash), connects only to this origin and cannot be framed;
  downloads are sandboxed.
"""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Iterable
from pathlib import Path

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from . import problems

UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
LOOPBACK = ("localhost", "127.0.0.1", "::1")


def default_hosts(bound: str | None) -> list[str]:
    """The hosts served by default: loopback names, and ``bound`` (the address the server
    listens on) unless it is a wildcard address."""
    hosts = list(LOOPBACK)
    if bound and bound not in ("0.0.0.0", "::", "") and bound not in hosts:
        hosts.append(bound)
    return hosts


def _host_only(value: str) -> str:
    """``example.org:8000`` -> ``example.org``; ``[::1]:8000`` -> ``::1``."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:].split("]", 1)[0]
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


def _inline_hashes(page: Path) -> list[str]:
    """CSP hashes of the page's inline scripts (its import map)."""
    text = page.read_text()
    hashes = []
    for body in re.findall(r"<script[^>]*>(.*?)</script>", text, flags=re.S):
        if body.strip():
            digest = hashlib.sha256(body.encode()).digest()
            hashes.append("'sha256-" + base64.b64encode(digest).decode() + "'")
    return hashes


def policies(page: Path) -> dict[str, str]:
    """Content-Security-Policy values: for the page, the API documentation and the rest."""
    scripts = " ".join(["'self'", *_inline_hashes(page)])
    page_policy = (f"default-src 'self'; script-src {scripts}; style-src 'self'; "
                   "img-src 'self' data: blob:; connect-src 'self'; worker-src 'self' blob:; "
                   "object-src 'none'; base-uri 'none'; form-action 'self'; "
                   "frame-ancestors 'none'")
    # Swagger UI and ReDoc (from fastapi-offline's assets) start from inline scripts and
    # styles; nothing from another origin (ReDoc's logo from a CDN is blocked too)
    docs_policy = ("default-src 'self'; script-src 'self' 'unsafe-inline'; "
                   "style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
                   "connect-src 'self'; worker-src 'self' blob:; object-src 'none'; "
                   "base-uri 'none'; frame-ancestors 'none'")
    other = "default-src 'none'; frame-ancestors 'none'; sandbox"
    return {"page": page_policy, "docs": docs_policy, "other": other}


class BrowserGuard:
    """The Host check, the cross-origin write check and the security headers (see the
    module's docstring), as ASGI middleware in front of everything."""

    def __init__(self, app: ASGIApp, *, hosts: Iterable[str], origins: Iterable[str],
                 page: Path) -> None:
        self.app = app
        self.hosts = {h.lower() for h in hosts}
        self.origins = {o.rstrip("/").lower() for o in origins}
        self.policies = policies(page)

    def _policy(self, path: str) -> str:
        if path == "/" or path.startswith("/static/page"):
            return self.policies["page"]
        if path.startswith(("/docs", "/redoc", "/static/docs")):
            return self.policies["docs"]
        return self.policies["other"]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers", [])}
        host = headers.get("host", "")
        policy = self._policy(scope.get("path", ""))
        refusal = None
        if "*" not in self.hosts and _host_only(host) not in self.hosts:
            refusal = problems.problem(400, f"this service does not answer for host "
                                            f"{host[:80]!r} (MAHF_ALLOWED_HOSTS)")
        elif scope.get("method") in UNSAFE and "origin" in headers:
            origin = headers["origin"].rstrip("/").lower()
            own = re.sub(r"^[a-z][a-z0-9+.-]*://", "", origin) == host.lower()
            if not own and origin not in self.origins:
                refusal = problems.problem(403, f"cross-origin request from "
                                                f"{headers['origin'][:80]!r} refused "
                                                "(MAHF_CORS_ORIGINS)")

        async def secured(message: Message) -> None:
            if message["type"] == "http.response.start":
                extra = [(b"x-content-type-options", b"nosniff"),
                         (b"x-frame-options", b"DENY"),
                         (b"referrer-policy", b"no-referrer"),
                         (b"content-security-policy", policy.encode())]
                present = {k.lower() for k, _ in message.get("headers", [])}
                message["headers"] = [*message.get("headers", []),
                                      *[(k, v) for k, v in extra if k not in present]]
            await send(message)

        if refusal is not None:
            await refusal(scope, receive, secured)
            return
        await self.app(scope, receive, secured)
