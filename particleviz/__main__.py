"""``python -m particleviz`` is the ``particleviz`` command."""

from .cli import entry

entry()
