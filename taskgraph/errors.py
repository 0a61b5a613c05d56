"""Errors of the task-graph package and the ``FILE:LINE:COL`` diagnostic formatter."""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass

__all__ = [
    "Diagnostic",
    "printable",
    "TaskGraphError",
    "AogError",
    "AogSyntaxError",
    "AogValidationError",
    "UnknownActionError",
    "ActionNotAllowedError",
]


_MAX_SHOWN = 100  # characters of a source line shown in a diagnostic


def printable(text: str) -> str:
    """``text`` with each control or format character but newline as one visible character, so
    an echoed line cannot drive the terminal (an escape sequence, a bell, a bidi override) and
    a caret stays under its column: C0 controls and DEL as their Unicode control pictures
    (U+2400...), other spaces as a space, the rest as U+FFFD."""
    if text.isprintable():
        return text
    out = []
    for c in text:
        if c.isprintable() or c == "\n":
            out.append(c)
        elif c < " " or c == "\x7f":
            out.append(chr(0x2400 + (ord(c) if c < " " else 0x21)))
        elif unicodedata.category(c) == "Zs":  # a no-break space, ...
            out.append(" ")
        else:
            out.append("\ufffd")
    return "".join(out)


@dataclass(frozen=True)
class Diagnostic:
    """One located problem in a source file.

    ``line`` and ``column`` are 1-based; ``end_column`` is exclusive. A diagnostic
    without a line (an unreadable file) renders as ``FILE: error: MESSAGE``.
    """

    filename: str
    message: str
    line: int | None = None
    column: int | None = None
    end_column: int | None = None
    source_line: str | None = None
    hint: str | None = None
    severity: str = "error"
    expected: tuple[str, ...] = ()

    def render(self) -> str:
        if self.line is None:
            head = f"{self.filename}: {self.severity}: {self.message}"
        else:
            head = f"{self.filename}:{self.line}:{self.column}: {self.severity}: {self.message}"
        if len(head) > 4 * _MAX_SHOWN:  # a message quoting a huge name
            head = head[: 4 * _MAX_SHOWN] + "..."
        out = [printable(head)]
        if self.line is not None and self.source_line is not None:
            number = f"{self.line:>4}"
            gutter = " " * len(number)
            text = printable(self.source_line.expandtabs(1))
            start = max((self.column or 1) - 1, 0)
            width = max((self.end_column or (start + 2)) - 1 - start, 1)
            if len(text) > _MAX_SHOWN:  # show a window of a long line around the caret
                left = max(0, start - _MAX_SHOWN // 2)
                text = ("..." if left else "") + text[left : left + _MAX_SHOWN] + "..."
                start = start - left + (3 if left else 0)
                width = min(width, len(text) - 3 - start)  # the caret stops where the shown text does
            out.append(f"{number} | {text}")
            out.append(f"{gutter} | {' ' * start}{'^' * width}")
        if self.hint:
            hint = self.hint if len(self.hint) <= 4 * _MAX_SHOWN else self.hint[: 4 * _MAX_SHOWN] + "..."
            out.append(f"  hint: {printable(hint)}")
        return "\n".join(out)


class TaskGraphError(Exception):
    """Root of every error raised by :mod:`taskgraph`. The CLI maps it to exit code 2."""

    exit_code = 2


class AogError(TaskGraphError):
    """A ``.aog`` source was refused; ``diagnostics`` holds every problem found."""

    def __init__(self, diagnostics: list[Diagnostic]):
        self.diagnostics = list(diagnostics)
        first = self.diagnostics[0] if self.diagnostics else None
        self.filename = first.filename if first else None
        self.line = first.line if first else None
        self.column = first.column if first else None
        self.end_column = first.end_column if first else None
        self.expected = first.expected if first else ()
        self.hint = first.hint if first else None
        super().__init__("\n".join(d.render() for d in self.diagnostics))


class AogSyntaxError(AogError):
    """The file is not in the grammar of the language (or cannot be read as text)."""


class AogValidationError(AogError):
    """The file parses but breaks a rule of the language (unknown name, cycle, ...)."""


class UnknownActionError(TaskGraphError, KeyError):
    """A name or label that is not an action of the task."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class ActionNotAllowedError(TaskGraphError):
    """A strict tracker observed an action the graph does not allow at that point.

    ``action`` and ``reason`` (as :func:`taskgraph.explain_not_allowed` states it) are set too.
    """

    action: str = ""
    reason: str = ""
