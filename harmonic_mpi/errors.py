"""Errors a user can cause. Commands print them as one line and exit 1."""


class UserError(Exception):
    """Bad input from a user: a file, an argument, a message. Never a bug."""


class MapError(UserError):
    """A map file that cannot be read or is malformed; the message names the file."""
