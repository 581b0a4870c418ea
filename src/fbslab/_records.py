"""Typed diagnostics: a dataclass base with a JSON form, shared by every stage.

The results that used to be free-form dicts (the joint identification's
``ForwardResult.info``, ``ForwardResult.bootstrap``, ``DirectFit.info``; the modal fit's
``ModalModel.info``, :class:`fbslab.modal.fit.FitInfo`) are dataclasses built on
:class:`Record`: attributes instead of keys, and :meth:`Record.to_dict` for the JSON form.
Reading them by key (``info["cost"]``, ``"cost" in info``, ``info.get``) still works for one
release and raises a :class:`DeprecationWarning`.
"""

from __future__ import annotations

import warnings
from dataclasses import fields
from typing import Any

from ._json import jsonable

__all__ = ["Record"]


class Record:
    """Base of the typed diagnostics (subclasses are dataclasses)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form: every field, nested records and arrays converted."""
        return jsonable({f.name: _plain(getattr(self, f.name)) for f in fields(self)})

    # ---------------------------------------------------------------- deprecated dict access
    def _deprecated(self, key: str) -> None:
        warnings.warn(f"{type(self).__name__}[{key!r}] is deprecated (the former dict "
                      f"interface, kept for one release): use the attribute .{key}",
                      DeprecationWarning, stacklevel=3)

    def __getitem__(self, key: str) -> Any:
        self._deprecated(key)
        if key not in self._names():
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        self._deprecated(key)
        return getattr(self, key) if key in self._names() else default

    def __contains__(self, key: object) -> bool:
        return key in self._names()

    def keys(self) -> list[str]:
        return list(self._names())

    def _names(self) -> tuple[str, ...]:
        return tuple(f.name for f in fields(self))


def _plain(x: Any) -> Any:
    if isinstance(x, Record):
        return x.to_dict()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x
