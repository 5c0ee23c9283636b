"""The one exception type that vlmfit raises for bad input.

Every user-facing failure (a missing file, a malformed view, NaN vertices, ids out of
range, no OpenGL context) is a :class:`VlmfitError` whose message is one line that
names the culprit. The CLI prints ``error: <message>`` and exits with status 2.
"""

from __future__ import annotations


class VlmfitError(ValueError):
    """Bad input or an unusable environment; the message is one line."""

    def __init__(self, message: str):
        message = " ".join(str(message).split())
        super().__init__(message)
