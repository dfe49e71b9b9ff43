"""What a store raises when its database cannot be reached or used.

Kept apart from the drivers, so the job manager and the API can name these
errors without importing psycopg.
"""

from __future__ import annotations


class StoreError(Exception):
    """The store cannot be reached or used (message: one line, no password)."""


class CellTakenError(StoreError):
    """Another live service already serves this cell id on this database."""
