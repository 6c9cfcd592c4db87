"""The server's access log never holds a credential: query values named like secrets are masked.

Pairing links carry their token in the fragment (never sent) and the QR code is inline,
so no request line holds a pairing token; this filter is the second line, for a client
that puts one (or any other secret) in a query string anyway.
"""

from __future__ import annotations

import logging
import re

_SECRET_QUERY = re.compile(r"((?:^|[?&])(?:token|code|password|key|secret)[^=&\s]*=)[^&\s\"]*", re.IGNORECASE)
_PAIR_PATH = re.compile(r"(/pair/)[^?\s\"]+")


def redact(text: str) -> str:
    """``/pair/<x>`` and secret-looking query values in ``text`` replaced by ``***``."""
    return _PAIR_PATH.sub(r"\1***", _SECRET_QUERY.sub(r"\1***", text))


class RedactSecrets(logging.Filter):
    """A filter for ``uvicorn.access``: its request line (an argument) is redacted."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        return True


def install_access_log_filter() -> None:
    """Add `RedactSecrets` to uvicorn's access logger (idempotent)."""
    logger = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, RedactSecrets) for f in logger.filters):
        logger.addFilter(RedactSecrets())
