"""Prompts, action text and the strict answer grammar (docs/method.md §3).

A completion is `<think> ... </think>` followed by `<answer>ACTION</answer>`; ACTION is one of
`-2U, -U, 0, +U, +2U` for the prompt's unit symbol U. Parsing is total: anything else is invalid
(`None`), never an exception.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

PROMPT_STYLES = ("compact", "full")
THINK_OPEN, THINK_CLOSE, ANSWER_OPEN, ANSWER_CLOSE = "<think>", "</think>", "<answer>", "</answer>"
HINT_PREFIX = "Wait..."
INVALID_ACTION = -99  # "no parsable action" in integer arrays and saved records


def action_text(a: int, unit: str = "Q") -> str:
    a = int(a)
    if a not in (-2, -1, 0, 1, 2):
        raise ValueError(f"action={a!r}; allowed: -2, -1, 0, 1, 2")
    if a == 0:
        return "0"
    return ("+" if a > 0 else "-") + ("2" if abs(a) == 2 else "") + unit


def action_texts(unit: str = "Q") -> list[str]:
    return [action_text(a, unit) for a in (-2, -1, 0, 1, 2)]


def parse_action_text(s: Any, unit: str = "Q") -> int | None:
    """`+2Q` -> 2 for unit Q; anything else (other unit, extra text) -> None."""
    if not isinstance(s, str) or not isinstance(unit, str) or not _UNIT_OK.match(unit):
        return None
    s = s.strip(WHITESPACE)
    if s == "0":
        return 0
    if len(s) < 2 or s[0] not in "+-":
        return None
    body = s[1:]
    if body == unit:
        mag = 1
    elif body == "2" + unit:
        mag = 2
    else:
        return None
    return mag if s[0] == "+" else -mag


# Whitespace around the tags and the action means ASCII space, tab, CR and LF only (not Unicode separators).
WHITESPACE = " \t\r\n"
_WS = "[ \t\r\n]*"
_UNIT_OK = re.compile(r"\A[A-Za-z][A-Za-z_]*\Z")
_COMPLETION_RE = re.compile(
    rf"\A{_WS}(?:<think>(?P<think>(?:(?!<think>|</think>|<answer>|</answer>).)*)</think>{_WS})?"
    rf"<answer>(?P<answer>(?:(?!<think>|</think>|<answer>|</answer>).)*)</answer>{_WS}\Z",
    re.DOTALL,
)


@dataclass(frozen=True)
class ParsedCompletion:
    action: int | None  # None: invalid
    reasoning: str | None
    answer_text: str | None
    has_think: bool

    @property
    def valid(self) -> bool:
        return self.action is not None


def completion_text(completion: Any) -> str | None:
    """A completion as trl hands it to reward functions: a string or a list of chat messages."""
    if isinstance(completion, str):
        return completion
    if isinstance(completion, dict):
        c = completion.get("content")
        return c if isinstance(c, str) else None
    if isinstance(completion, (list, tuple)) and completion:
        last = completion[-1]
        if isinstance(last, dict) and isinstance(last.get("content"), str):
            return last["content"]
    return None


def parse_completion(completion: Any, unit: str = "Q") -> ParsedCompletion:
    """Strict and total: never raises."""
    try:
        text = completion_text(completion)
        if text is None:
            return ParsedCompletion(None, None, None, False)
        m = _COMPLETION_RE.match(text)
        if m is None:
            return ParsedCompletion(None, None, None, False)
        answer = m.group("answer")
        return ParsedCompletion(
            parse_action_text(answer, unit), m.group("think"), answer, m.group("think") is not None
        )
    except Exception:  # totality is the contract; a pathological input is just invalid
        return ParsedCompletion(None, None, None, False)


def parse_action(completion: Any, unit: str = "Q") -> int | None:
    return parse_completion(completion, unit).action


# --------------------------------------------------------------------------------------------
# Numbers as shown
# --------------------------------------------------------------------------------------------
COMPACT_WIDTH = 3  # integer digits of compact prompts: every temperature of the supported range has the same width


def fmt_signed(t: int, width: int = COMPACT_WIDTH) -> str:
    """Fixed-width signed one-decimal number from integer tenths: 74 -> '+007.4', -53 -> '-005.3'."""
    t = int(t)
    sign = "-" if t < 0 else "+"
    q, r = divmod(abs(t), 10)
    return f"{sign}{q:0{width}d}.{r}"


def fmt_plain(t: int) -> str:
    """Plain one-decimal number from integer tenths: 74 -> '7.4', -53 -> '-5.3'."""
    t = int(t)
    q, r = divmod(abs(t), 10)
    return f"{'-' if t < 0 else ''}{q}.{r}"


# --------------------------------------------------------------------------------------------
# Prompts
# --------------------------------------------------------------------------------------------
FULL_SYSTEM = (
    "You are the action agent of a closed-loop thermal controller. Each step you read the zone "
    "temperature T and choose the heating/cooling power as a multiple of the unit {u}.\n"
    "Apply the rules in this priority order; the first rule that matches decides:\n"
    "1. safety_high: if T >= T_safe_high, answer -2{u}.\n"
    "2. safety_low: if T <= T_safe_low, answer +2{u}.\n"
    "3. upper_band: if T > T_high, answer -{u}.\n"
    "4. lower_band: if T < T_low, answer +{u}.\n"
    "5. latch_heat: if T_low <= T <= T_high and the previous action was positive, answer +{u}.\n"
    "6. latch_cool: if T_low <= T <= T_high and the previous action was negative, answer -{u}.\n"
    "7. default: otherwise, answer 0.\n"
    "Compare the numbers exactly as written. Think step by step inside <think> </think>, then give "
    "only the action inside <answer> </answer>, one of: {choices}."
)


def _compact_user(T: int, lo: int, hi: int, slo: int, shi: int, a_prev: int, unit: str) -> str:
    return (
        f"T={fmt_signed(T)} lo={fmt_signed(lo)} hi={fmt_signed(hi)} slo={fmt_signed(slo)} "
        f"shi={fmt_signed(shi)} prev={action_text(a_prev, unit)} unit={unit}"
    )


def _full_user(T: int, lo: int, hi: int, slo: int, shi: int, a_prev: int, unit: str) -> str:
    return (
        f"State: T = {fmt_plain(T)} degC; previous action = {action_text(a_prev, unit)}.\n"
        f"Requirement: T_low = {fmt_plain(lo)}, T_high = {fmt_plain(hi)}, "
        f"T_safe_low = {fmt_plain(slo)}, T_safe_high = {fmt_plain(shi)} (degC).\n"
        f"Which action now?"
    )


def compact_state_text(row: dict[str, Any]) -> str:
    """The compact state line of a row in one-decimal floats (what the Reprompt Agent is shown, too)."""
    from .spec import to_tenths

    t = {k: int(to_tenths(row[k])) for k in ("T", "T_low", "T_high", "T_safe_low", "T_safe_high")}
    return _compact_user(t["T"], t["T_low"], t["T_high"], t["T_safe_low"], t["T_safe_high"], int(row["a_prev"]),
                         row.get("unit", "Q"))


def hint_suffix(hint: str | None) -> str:
    return f"\nHint: {hint}" if hint else ""


def with_hint(messages: list[dict[str, str]], hint: str | None) -> list[dict[str, str]]:
    """A copy of chat messages whose last (user) turn ends with the hint, as `render_prompt(..., hint)` writes it."""
    out = [dict(m) for m in messages]
    out[-1]["content"] += hint_suffix(hint)
    return out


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
    if style == "compact":
        return [{"role": "user", "content": _compact_user(T, T_low, T_high, T_safe_low, T_safe_high, a_prev, unit)
                 + hint_suffix(hint)}]
    if style == "full":
        system = FULL_SYSTEM.format(u=unit, choices=", ".join(action_texts(unit)))
        user = _full_user(T, T_low, T_high, T_safe_low, T_safe_high, a_prev, unit) + hint_suffix(hint)
        return [{"role": "system", "content": system}, {"role": "user", "content": user}]
    raise ValueError(f"prompt style={style!r}; allowed: {list(PROMPT_STYLES)}")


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
    return [
        render_prompt(t, lo, hi, slo, shi, ap, u, style, h)
        for t, lo, hi, slo, shi, ap, u, h in zip(*cols, units, hs)
    ]


_UNIT_IN_PROMPT = re.compile(r"unit=([A-Za-z_]+)|previous action = [+-]2?([A-Za-z_]+)|answer -2([A-Za-z_]+)")


def unit_of_prompt(messages: Any, default: str = "Q") -> str:
    """Recover the unit symbol a prompt asks for (both styles carry it)."""
    text = messages if isinstance(messages, str) else "\n".join(m.get("content", "") for m in messages)
    m = _UNIT_IN_PROMPT.search(text)
    if m is None:
        return default
    return next(g for g in m.groups() if g)
