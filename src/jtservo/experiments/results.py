"""What an experiment measured: frozen dataclasses whose :meth:`Result.summary` is the
JSON the command line prints (``--json``) and the run record keeps.

A result reads like that JSON too (``result["steady_force_n"]``), as a mapping view of
:meth:`~Result.summary`; its fields are the typed way to the same values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar


def _plain(value: Any) -> Any:
    """A field's value as JSON-ready data: nested results by their summaries."""
    if isinstance(value, Result):
        return value.summary()
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


class Result:
    """Base of the experiments' results (subclasses are frozen dataclasses).

    Attributes:
        optional: fields left out of the summary when they are None (a slide's figures
            without a slide, a dump's without dumping).
    """

    optional: ClassVar[frozenset[str]] = frozenset()

    def summary(self) -> dict[str, Any]:
        """The result as the JSON-ready mapping of its fields, in their order."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is None and f.name in self.optional:
                continue
            out[f.name] = _plain(value)
        return out

    def __getitem__(self, key: str) -> Any:
        return self.summary()[key]

    def __contains__(self, key: object) -> bool:
        return key in self.summary()
