"""Watch an engine's open write transactions: whether some work ran inside one."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy import Engine, event


class WriteWatch:
    """Counts the write transactions open at each moment (``open``) and begun in all (``begun``)."""

    def __init__(self) -> None:
        self.open: set[int] = set()
        self.begun = 0

    def began(self, conn) -> None:
        if conn.get_execution_options().get("assistlab_write"):
            self.open.add(id(conn.connection))
            self.begun += 1

    def ended(self, conn) -> None:
        self.open.discard(id(conn.connection))


@contextmanager
def watching_writes(engine: Engine) -> Iterator[WriteWatch]:
    watch = WriteWatch()
    hooks = (("begin", watch.began), ("commit", watch.ended), ("rollback", watch.ended))
    for name, fn in hooks:
        event.listen(engine, name, fn)
    try:
        yield watch
    finally:
        for name, fn in hooks:
            event.remove(engine, name, fn)
