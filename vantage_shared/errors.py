"""Errors shared by the CLI and the commands (kept out of ``vantage.cli`` so the
class is the same object when the CLI runs as ``python -m vantage.cli``)."""


class UserError(Exception):
    """An error the user can fix; the CLI prints it as one line, exit 2."""
