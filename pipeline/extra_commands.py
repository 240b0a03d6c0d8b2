"""Commands of the later stages, registered lazily (their imports are heavy)."""

from __future__ import annotations
