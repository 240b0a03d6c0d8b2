"""What the protocols share."""

from __future__ import annotations

from typing import Any


def common_options(cfg: Any) -> dict[str, Any]:
    """The options of a run with the rule validator and expert fallback, in the recipe's unit Q."""
    return {"validator": "rules", "fallback": "expert", "unit": "Q", "reprompt": cfg.reprompt}
