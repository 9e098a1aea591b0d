"""The CLI's one error type, in a module of its own so every command module raises the same
class (``python -m nearbit.cli.main`` would otherwise have two copies of it)."""
from __future__ import annotations


class UserError(Exception):
    """A mistake of the user's, reported in one line."""
