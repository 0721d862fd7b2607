"""tqdm progress bars on standard error, shown only where asked and on a terminal."""

from __future__ import annotations

import os
import sys


def progress_bar(enabled: bool = True, **kwargs):
    """A tqdm bar on standard error, disabled unless ``enabled`` and standard error is a terminal."""
    from tqdm import tqdm

    enabled = enabled and sys.stderr.isatty()
    columns, rows = _terminal_size() if enabled else (None, None)
    return tqdm(file=sys.stderr, disable=not enabled, ncols=columns, nrows=rows, **kwargs)


def _terminal_size() -> tuple[int, int]:
    """The terminal's (columns, rows); 80 x 24 where it reports 0 x 0 (a pseudo-terminal without a size, where
    tqdm would hide the bar)."""
    try:
        size = os.get_terminal_size(sys.stderr.fileno())
    except OSError:
        return 80, 24
    return size.columns or 80, size.lines or 24
