"""The warnings of reading a file: what it changed or could not use, for the run's report."""

from __future__ import annotations


class LoadWarning(UserWarning):
    """What reading a file changed or could not use, for the run's report: normals that
    were not unit length (normalised), a texture missing (:class:`TextureWarning`)."""


class TextureWarning(LoadWarning):
    """A texture the mesh names is missing or unreadable (the mesh is read without it), or
    one of several is read. ``reason`` says what, without the consequence."""

    def __init__(self, reason: str, consequence: str = "the mesh is read without it") -> None:
        super().__init__(f"{reason}; {consequence}" if consequence else reason)
        self.reason = reason
