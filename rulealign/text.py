"""Prompts, action text and the strict answer grammar (docs/method.md §3), for the state layout of the default
rule table (rules/thermal.yaml: T, its thresholds, a_prev and a unit symbol).

A completion is `<think> ... </think>` followed by `<answer>ACTION</answer>`; ACTION is one of the table's
action texts for the prompt's unit symbol U (`-2U, -U, 0, +U, +2U` for the thermal table). Parsing is total:
anything else is invalid (`None`), never an exception. What is written comes from the table
(rulealign.ruletable.text); this module gives it the thermal layout's positional and row forms.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .ruletable import default_table
from .ruletable import text as _t
from .ruletable.grammar import (  # noqa: F401  (re-exported: the grammar is the same for every table)
    ANSWER_CLOSE,
    ANSWER_OPEN,
    HINT_PREFIX,
    INVALID_ACTION,
    THINK_CLOSE,
    THINK_OPEN,
    WHITESPACE,
    ParsedCompletion,
    completion_text,
    hint_suffix,
    with_hint,
)

PROMPT_STYLES = ("compact", "full")
TABLE = default_table()
_KEYS = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high")


def action_text(a: int, unit: str = "Q") -> str:
    a = int(a)
    if a not in TABLE.action_values:
        raise ValueError(f"action={a!r}; allowed: {', '.join(str(v) for v in sorted(TABLE.action_values))}")
    return _t.action_text(TABLE, a, unit)


def action_texts(unit: str = "Q") -> list[str]:
    return [action_text(a, unit) for a in sorted(TABLE.action_values)]


def parse_action_text(s: Any, unit: str = "Q") -> int | None:
    """`+2Q` -> 2 for unit Q; anything else (other unit, extra text) -> None."""
    if not isinstance(unit, str):
        return None
    return _t.parse_action_text(TABLE, s, unit)


def parse_completion(completion: Any, unit: str = "Q") -> ParsedCompletion:
    """Strict and total: never raises."""
    return _t.parse_completion(TABLE, completion, unit if isinstance(unit, str) else "\0")


def parse_action(completion: Any, unit: str = "Q") -> int | None:
    return parse_completion(completion, unit).action


# --------------------------------------------------------------------------------------------
# Numbers as shown
# --------------------------------------------------------------------------------------------
COMPACT_WIDTH = _t.compact_width(TABLE)  # integer digits of compact prompts: every number of the range fits


def fmt_signed(t: int, width: int = COMPACT_WIDTH) -> str:
    """Fixed-width signed one-decimal number from integer tenths: 74 -> '+007.4', -53 -> '-005.3'."""
    return _t.fmt_signed(t, width, 1)


def fmt_plain(t: int) -> str:
    """Plain one-decimal number from integer tenths: 74 -> '7.4', -53 -> '-5.3'."""
    return _t.fmt_plain(t, 1)


# --------------------------------------------------------------------------------------------
# Prompts
# --------------------------------------------------------------------------------------------
def _state(T: int, lo: int, hi: int, slo: int, shi: int, a_prev: int) -> dict[str, int]:
    return {"T": int(T), "T_low": int(lo), "T_high": int(hi), "T_safe_low": int(slo), "T_safe_high": int(shi),
            "a_prev": int(a_prev)}


def compact_state_text(row: dict[str, Any]) -> str:
    """The compact state line of a row in one-decimal floats (what the Reprompt Agent is shown, too)."""
    from .spec import to_tenths

    s = {k: int(to_tenths(row[k])) for k in _KEYS}
    return _t.compact_user(TABLE, {**s, "a_prev": int(row["a_prev"])}, row.get("unit", "Q"))


def render_prompt(
    T: int,
    T_low: int,
    T_high: int,
    T_safe_low: int,
    T_safe_high: int,
    a_prev: int,
    unit: str = "Q",
    style: str = "compact",
    hint: str | None = None,
) -> list[dict[str, str]]:
    """Chat messages for one state given in integer tenths; the optional hint is appended to the user turn."""
    if style not in PROMPT_STYLES:
        raise ValueError(f"prompt style={style!r}; allowed: {list(PROMPT_STYLES)}")
    return _t.render_prompt(TABLE, _state(T, T_low, T_high, T_safe_low, T_safe_high, a_prev), unit, style, hint)


def render_prompts(
    T: Sequence[int],
    T_low: Sequence[int],
    T_high: Sequence[int],
    T_safe_low: Sequence[int],
    T_safe_high: Sequence[int],
    a_prev: Sequence[int],
    unit: Sequence[str] | str = "Q",
    style: str = "compact",
    hints: Sequence[str | None] | None = None,
) -> list[list[dict[str, str]]]:
    """Batch version of render_prompt (integer-tenths arrays)."""
    if style not in PROMPT_STYLES:
        raise ValueError(f"prompt style={style!r}; allowed: {list(PROMPT_STYLES)}")
    n = len(T)
    units = [unit] * n if isinstance(unit, str) else list(unit)
    cols = [np.asarray(x).tolist() for x in (T, T_low, T_high, T_safe_low, T_safe_high, a_prev)]
    hs = hints if hints is not None else [None] * n
    return [_t.render_prompt(TABLE, _state(*vals), u, style, h) for *vals, u, h in zip(*cols, units, hs)]


def unit_of_prompt(messages: Any, default: str = "Q") -> str:
    """Recover the unit symbol a prompt asks for (both styles carry it)."""
    return _t.unit_of_prompt(TABLE, messages) or default
