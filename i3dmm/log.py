"""Logging set-up for workflow scripts and the CLI (one log file per rule)."""

from __future__ import annotations

import logging
import sys


def setup_logging(path: str | None = None, name: str = "i3dmm") -> logging.Logger:
    """Log INFO and up to ``path`` (if given) and stderr; capture warnings too."""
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
    return logging.getLogger(name)
