"""Jinja2 rendering: a page and its fragments from one template, chosen by ``HX-Request``."""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path
from typing import Any

from fastapi import Request
from fastapi.responses import HTMLResponse
from jinja2 import Environment, FileSystemLoader, StrictUndefined, select_autoescape

import app as _app_package
from app.accounts.cookies import csrf_token_for_request
from app.web.formatting import FILTERS


def _project_dir(name: str) -> Path:
    # An editable install runs from the repository; the image copies templates/ and
    # static/ beside the installed package's working directory.
    beside = Path(_app_package.__file__).resolve().parent.parent / name
    return beside if beside.is_dir() else Path.cwd() / name


TEMPLATES_DIR = _project_dir("templates")
STATIC_DIR = _project_dir("static")


def _number(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}f}"


def _when(value: dt.datetime | None) -> str:
    if value is None:
        return "–"
    return value.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "–"
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


environment = Environment(
    loader=FileSystemLoader(str(TEMPLATES_DIR)),
    autoescape=select_autoescape(("html",)),
    undefined=StrictUndefined,
    trim_blocks=True,
    lstrip_blocks=True,
)
environment.filters.update(number=_number, when=_when, duration=_duration, **FILTERS)


def is_htmx(request: Request) -> bool:
    return request.headers.get("hx-request") == "true"


def base_context(request: Request) -> dict[str, Any]:

    return {
        "request": request,
        "csrf_token": csrf_token_for_request(request) or "",
        "principal": getattr(request.state, "principal", None),
    }


def render_block(name: str, block: str, context: dict[str, Any]) -> str:
    """One named block of a page template, rendered alone (the fragment htmx swaps in)."""
    template = environment.get_template(name)
    return "".join(template.blocks[block](template.new_context(context)))


def render(
    request: Request,
    name: str,
    context: dict[str, Any] | None = None,
    *,
    fragment: str | None = None,
    force_fragment: bool = False,
    status_code: int = 200,
    headers: dict[str, str] | None = None,
) -> HTMLResponse:
    """The whole page ``name``; or, for an htmx request (or ``force_fragment``), its block ``fragment``.

    ``Vary: HX-Request`` keeps caches from serving one for the other.
    """
    ctx = {**base_context(request), **(context or {})}
    if fragment is not None and (force_fragment or is_htmx(request)):
        body = render_block(name, fragment, ctx)
    else:
        body = environment.get_template(name).render(ctx)
    response = HTMLResponse(body, status_code=status_code, headers=headers)
    response.headers["Vary"] = "HX-Request"
    response.headers.setdefault("Cache-Control", "no-store")
    return response
