"""Typed diagnostics of the joint identification: :class:`fbslab._records.Record` (shared)."""

from .._records import Record

__all__ = ["Record"]
