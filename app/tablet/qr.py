"""The pairing link as a QR code, inline: an SVG ``data:`` URL (the CSP allows ``img-src data:``).

Inline, so the link (and the token in it) never travels in a request line of its own,
where access logs and proxies would keep it.
"""

from __future__ import annotations

import base64
import io

import segno


def qr_data_url(link: str) -> str:
    """``data:image/svg+xml;base64,...`` of ``link`` as a QR code (no script: segno writes paths only)."""
    buffer = io.BytesIO()
    segno.make(link, error="m").save(
        buffer, kind="svg", scale=8, border=3, xmldecl=False, dark="#1d2733", light="#ffffff", title="Pairing QR code"
    )
    return "data:image/svg+xml;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")
