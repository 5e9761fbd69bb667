"""How the ground station speaks to its user on stderr: one line per event, prefixed with its name."""

from __future__ import annotations

import sys

PROG = "ndido-gcs"
CLEAR_LINE = "\r\x1b[K"  # back to the start of the terminal line and erase it (ANSI, as tqdm does)


def log(text: str) -> None:
    # On a terminal an event line first erases watch's live status line, which is then redrawn below it.
    prefix = CLEAR_LINE if sys.stderr.isatty() else ""
    print(f"{prefix}{PROG}: {text}", file=sys.stderr, flush=True)


def warn(text: str) -> None:
    """A warning: the session goes on (a recording stopped at its cap or on a full disk)."""
    log(f"warning: {text}")
