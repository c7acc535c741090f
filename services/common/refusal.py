"""The one refusal every service raises: a machine-readable code and a message naming what was
wrong. The bus turns it into the ErrorReply the caller's BusError carries (same code)."""

from __future__ import annotations


class Refused(Exception):
    """A request refused; `code` becomes ErrorReply.code, `message` its text."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        """Machine-readable reason."""
        self.message = message
        """Human-readable reason naming what was wrong."""
