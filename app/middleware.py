"""ASGI middleware of every request: the security headers, the body limit, no NUL characters.

Plain ASGI rather than ``@app.middleware("http")``: Starlette's BaseHTTPMiddleware runs
the app in a task of its own and streams the response through a queue, which costs every
request time on the event loop.
"""

from __future__ import annotations

import json
from urllib.parse import parse_qsl

from starlette.datastructures import UploadFile
from starlette.requests import Request

from app.error_handlers import error_body
from app.validation import NUL_RULE, field_path, find_nul

SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; frame-ancestors 'none'; base-uri 'self'; form-action 'self'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "same-origin",
    "X-Frame-Options": "DENY",
}


class SecurityHeaders:
    """Add `SECURITY_HEADERS` to every HTTP response that does not set them itself."""

    _HEADERS = [(name.lower().encode(), value.encode()) for name, value in SECURITY_HEADERS.items()]

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                headers = list(message.get("headers") or [])
                present = {name.lower() for name, _ in headers}
                headers += [(name, value) for name, value in self._HEADERS if name not in present]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


class BodySizeLimit:
    """Refuse request bodies over the limit (413) before they are read into memory."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            return await _too_large(send, self.max_bytes)
        seen = 0
        overflowed = started = False

        async def limited_receive():
            nonlocal seen, overflowed
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    overflowed = True
                    raise _BodyTooLarge()
            return message

        async def guarded_send(message):
            nonlocal started
            if overflowed:
                # The app may catch the overflow while it parses the body (FastAPI answers
                # 400 "error parsing the body"): a body streamed without Content-Length
                # must get the same 413 as one that declared its size.
                if message["type"] == "http.response.start" and not started:
                    started = True
                    await _too_large(send, self.max_bytes)
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except _BodyTooLarge:
            if not started:
                await _too_large(send, self.max_bytes)


class _BodyTooLarge(Exception):
    pass


async def _too_large(send, limit: int) -> None:
    body = json.dumps(error_body(f"request body must be at most {limit} bytes", "payload_too_large")).encode()
    # Sent from outside the app (the limit wraps it), so the security headers are added here.
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    headers += [(name.lower().encode(), value.encode()) for name, value in SECURITY_HEADERS.items()]
    await send({"type": "http.response.start", "status": 413, "headers": headers})
    await send({"type": "http.response.body", "body": body})


class RefuseNul:
    """422 naming the field for a NUL character in a query parameter or a JSON or form body.

    PostgreSQL cannot store a NUL in text or JSONB (the driver raises: a 500, the anonymous
    login included), SQLite stores it, so both backends refuse it here the same way, before
    any handler or query sees it. The body is scanned for the bytes of a NUL (``\\u0000`` in
    JSON, ``%00`` in a form, a raw NUL in a multipart part) and only parsed when they occur;
    a file part is its reader's business (a protocol file is checked where it is parsed).
    """

    _SAFE = frozenset({"GET", "HEAD", "OPTIONS"})

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        query = scope.get("query_string") or b""
        if b"%00" in query or b"\x00" in query:
            for name, value in parse_qsl(query.decode("latin-1"), keep_blank_values=True):
                if "\x00" in name or "\x00" in value:
                    return await _refuse_nul(send, ("query", name))
        if scope["method"] in self._SAFE:
            return await self.app(scope, receive, send)
        body, complete = await _read_body(receive)
        if not complete:
            return  # the client went away before its body ended: nobody to answer
        replayed = False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        loc = await _nul_location(scope, body, replay)
        if loc is not None:
            return await _refuse_nul(send, loc)
        replayed = False
        await self.app(scope, replay, send)


async def _read_body(receive) -> tuple[bytes, bool]:
    """The whole request body, and False if the client disconnected before its end."""
    chunks = []
    while True:
        message = await receive()
        if message["type"] != "http.request":
            return b"".join(chunks), False
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            return b"".join(chunks), True


async def _nul_location(scope, body: bytes, receive) -> tuple | None:
    content_type = dict(scope.get("headers") or []).get(b"content-type", b"").split(b";")[0].strip().lower()
    if content_type == b"application/json" or content_type.endswith(b"+json"):
        if b"\\u0000" not in body:
            return None  # a raw NUL byte is not JSON at all: the app answers that itself
        try:
            loc = find_nul(json.loads(body))
        except (ValueError, RecursionError):
            return None
        return None if loc is None else ("body", *loc)
    if content_type == b"application/x-www-form-urlencoded":
        if b"%00" not in body and b"\x00" not in body:
            return None
        for name, value in parse_qsl(body.decode("utf-8", "replace"), keep_blank_values=True):
            if "\x00" in name or "\x00" in value:
                return ("body", name)
        return None
    if content_type == b"multipart/form-data" and b"\x00" in body:
        form = await Request(scope, receive).form()
        try:
            for name, value in form.multi_items():
                if not isinstance(value, UploadFile) and ("\x00" in name or "\x00" in value):
                    return ("body", name)
        finally:
            await form.close()
    return None


async def _refuse_nul(send, loc: tuple) -> None:
    field = field_path(loc)
    message = f"{field} {NUL_RULE}"
    errors = [{"loc": list(loc), "field": field, "msg": message, "type": "nul_character"}]
    body = json.dumps(error_body(message, "validation_error", errors)).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    await send({"type": "http.response.start", "status": 422, "headers": headers})
    await send({"type": "http.response.body", "body": body})
