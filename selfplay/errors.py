"""The one exception the CLI turns into a one-line error and exit code 2."""


class UsageError(Exception):
    """Bad input from the user (a name, a path, a number): reported in one line, never a traceback."""
