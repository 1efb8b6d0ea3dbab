"""Errors the user can fix. The CLI prints their one sentence and exits with status 2."""

from __future__ import annotations


class UserError(Exception):
    """A mistake the user can fix (bad file, bad parameter, missing weights).

    The message must be one sentence naming the file or parameter at fault and what to do;
    the CLI prints it without a traceback and exits with status 2, and nothing already
    computed is lost.
    """
