"""Progress on stderr: a bar on a terminal, nothing when piped."""

from __future__ import annotations

import io

from app.exports.progress import Progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_on_a_terminal_and_silence_when_piped():
    tty, pipe = _Tty(), io.StringIO()
    for stream in (tty, pipe):
        p = Progress("export long", stream=stream)
        p.start(4)
        for _ in range(4):
            p.advance()
        p.finish()
    assert pipe.getvalue() == ""
    assert tty.getvalue().startswith("\rexport long [") and tty.getvalue().endswith("] 4/4\n")
    assert "#" * 30 in tty.getvalue()
