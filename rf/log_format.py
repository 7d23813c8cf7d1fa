"""Log lines that user-supplied text cannot forge: control characters in messages are escaped.

E-stop reasons, lease holder names and the like reach the log from the network. A newline in one
would start a fake log line, an ANSI escape would repaint the operator's terminal, a bidi override
would reorder what is read. `SafeFormatter` escapes every such character in the message part of a
record (tracebacks keep their own newlines), so no call site has to remember to.
"""

from __future__ import annotations

import logging
import unicodedata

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
    def formatMessage(self, record: logging.LogRecord) -> str:
        record.message = escape_control(record.message)
        return super().formatMessage(record)


def configure_logging(level: int) -> None:
    """The `rf` command's logging: one stderr handler with the escaping formatter."""
    handler = logging.StreamHandler()
    handler.setFormatter(SafeFormatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=level, handlers=[handler], force=True)
