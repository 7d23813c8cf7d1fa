"""Logging for the `rf` command: a level, plain lines on stderr, and optionally JSON lines in a file.

The JSON-lines file carries every record's `extra` fields as keys, so audit records
(`rf.audit`: who did what to the robot, from where) can be filtered and replayed with `jq`.

User-supplied text (e-stop reasons, lease holder names) reaches the log from the network. A newline
in one would start a fake log line, an ANSI escape would repaint the operator's terminal, a bidi
override would reorder what is read: `SafeFormatter` escapes every such character in the message
of a plain line (tracebacks keep their own newlines), so no call site has to remember to; JSON
lines are escaped by JSON itself.
"""

from __future__ import annotations

import datetime
import json
import logging
import pathlib
import unicodedata

LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
# Attributes every LogRecord has; anything else on a record came in through `extra=`.
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime", "taskName"}


# Unicode categories escaped: controls (incl. \n \r \t ESC), format characters (bidi overrides,
# zero-width joiners), line and paragraph separators.
_ESCAPED_CATEGORIES = frozenset({"Cc", "Cf", "Zl", "Zp"})


def escape_control(text: str) -> str:
    """`text` with each control/format character written as a `\\xNN` / `\\uNNNN` escape."""
    if text.isprintable():
        return text
    out = []
    for ch in text:
        if unicodedata.category(ch) in _ESCAPED_CATEGORIES:
            code = ord(ch)
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}")
        else:
            out.append(ch)
    return "".join(out)


class SafeFormatter(logging.Formatter):
    """The plain stderr line, with control characters in the message escaped."""

    def formatMessage(self, record: logging.LogRecord) -> str:
        record.message = escape_control(record.message)
        return super().formatMessage(record)


class JsonLinesFormatter(logging.Formatter):
    """One JSON object a record: UTC time (ISO 8601), level, logger, message and the `extra` fields."""

    def format(self, record: logging.LogRecord) -> str:
        doc = {
            "time": datetime.datetime.fromtimestamp(record.created, datetime.timezone.utc).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        doc.update({k: v for k, v in vars(record).items() if k not in _STANDARD})
        if record.exc_info:
            doc["exception"] = self.formatException(record.exc_info)
        return json.dumps(doc, default=str)


def configure(level: str = "INFO", json_path: pathlib.Path | None = None) -> None:
    """Root logging: `level` on stderr, and every record of that level into `json_path` (appended)."""
    handlers: list[logging.Handler] = [logging.StreamHandler()]
    handlers[0].setFormatter(SafeFormatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    if json_path is not None:
        file_handler = logging.FileHandler(json_path, encoding="utf-8")
        file_handler.setFormatter(JsonLinesFormatter())
        handlers.append(file_handler)
    logging.basicConfig(level=level, handlers=handlers, force=True)
