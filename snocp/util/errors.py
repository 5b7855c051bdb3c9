"""The one-line error of a problem file, and how a key is shown in it."""

from __future__ import annotations

from typing import Any


class ConfigError(ValueError):
    """A problem file that cannot be used; the message is one line for the user."""


def key_text(key: Any) -> str:
    """A key as a field name in a one-line message (repr where it would not print as one line)."""
    text = str(key)
    return text if text.isprintable() and text.strip() == text and text else repr(text)
