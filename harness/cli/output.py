"""What the command line shows while it works: stage messages on standard error (the ``harness`` and ``flexarm``
loggers at INFO) and tqdm progress bars, both only without ``--quiet``, the bars only on a terminal."""

from __future__ import annotations

import logging
import sys

LOGGERS = ("harness", "flexarm")
_state = {"quiet": False, "handler": None}


def configure(quiet: bool) -> None:
    """Stage messages to standard error, or none with ``quiet``; called once per command."""
    _state["quiet"] = quiet
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    for name in LOGGERS:
        logger = logging.getLogger(name)
        if _state["handler"] is not None:
            logger.removeHandler(_state["handler"])
        logger.addHandler(handler)
        logger.setLevel(logging.WARNING if quiet else logging.INFO)
        logger.propagate = False
    _state["handler"] = handler


def progress_enabled() -> bool:
    return not _state["quiet"] and sys.stderr.isatty()


def progress_bar(**kwargs):
    """A tqdm bar on standard error (none with --quiet or when standard error is not a terminal)."""
    from harness.progress import progress_bar as bar

    return bar(enabled=not _state["quiet"], **kwargs)
