"""Errors a user can cause. Commands print them as one line and exit 1."""
import argparse


class UserError(Exception):
    """Bad input from a user: a file, an argument, a message. Never a bug."""


class MapError(UserError):
    """A map file that cannot be read or is malformed; the message names the file."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a bad argument raises UserError (argparse prints a usage block and
    exits 2; here 2 can mean something else, and every error is one line)."""

    def error(self, message):
        raise UserError(message)
