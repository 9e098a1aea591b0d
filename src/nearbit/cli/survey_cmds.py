"""Survey-product commands (``nearbit field | survey | qc``), registered on the main group."""
from __future__ import annotations


def register(cli) -> None:
    """Add the survey commands to the ``nearbit`` group."""
