"""The exception every input check raises for a refused input (the command line's and the
service's checks are the same: :mod:`mahf.rewrite`)."""

from __future__ import annotations


class UploadError(Exception):
    """A refused input: the HTTP status the service answers with (4xx) and a message that
    names no server path (the command line prints the message)."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail

    def __reduce__(self):  # raised in a checker process, re-raised in the API process
        return (UploadError, (self.status, self.detail))
