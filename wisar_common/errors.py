"""The one error type every stage raises for bad input from the user."""

from __future__ import annotations


class InputError(Exception):
    """Bad input from the user: a file, a field or an option.

    The command line prints ``str(error)`` as one line and exits with status 2.
    The message should say what was expected, what came, and what to do.
    """
