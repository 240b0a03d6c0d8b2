"""Per-table caches: what is derived from a rule table once (prompt widths, pair widths, gates), kept per table."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

_T = TypeVar("_T")


def per_table(fn: Callable[[Any], _T]) -> Callable[[Any], _T]:
    """Cache fn(table) per table object (tables are immutable; keyed by identity, as they hold dicts)."""
    cache: dict[int, tuple[Any, _T]] = {}

    @functools.wraps(fn)
    def cached(table: Any) -> _T:
        hit = cache.get(id(table))
        if hit is not None and hit[0] is table:
            return hit[1]
        out = fn(table)
        cache[id(table)] = (table, out)
        return out

    return cached
