"""Logging set-up for workflow scripts and the CLI (one log file per rule)."""

from __future__ import annotations

import logging
import sys


def setup_logging(path: str | None = None, name: str = "i3dmm") -> logging.Logger:
    """Log INFO and up to ``path`` (if given) and stderr; capture warnings and log an uncaught
    exception (with its traceback) before the process exits."""
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if path:
        handlers.append(logging.FileHandler(path, mode="w"))
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        handlers=handlers,
        force=True,
    )
    logging.captureWarnings(True)
    logger = logging.getLogger(name)

    def log_uncaught(exc_type, exc, tb):
        # the cause lands in the rule's log file too; Python still exits with status 1
        logger.error("failed: %s", exc, exc_info=(exc_type, exc, tb))

    sys.excepthook = log_uncaught
    return logger
