"""Logging for the `rf` command: a level, plain lines on stderr, and optionally JSON lines in a file.

The JSON-lines file carries every record's `extra` fields as keys, so audit records
(`rf.audit`: who did what to the robot, from where) can be filtered and replayed with `jq`.
"""

from __future__ import annotations

import datetime
import json
import logging
import pathlib

LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
# Attributes every LogRecord has; anything else on a record came in through `extra=`.
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime", "taskName"}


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
    handlers[0].setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    if json_path is not None:
        file_handler = logging.FileHandler(json_path, encoding="utf-8")
        file_handler.setFormatter(JsonLinesFormatter())
        handlers.append(file_handler)
    logging.basicConfig(level=level, handlers=handlers, force=True)
