"""The answer grammar every rule table shares: `<think> ... </think>` (optional) then `<answer>ACTION</answer>`,
with ACTION one of the table's action texts. Parsing is total: anything else is invalid (`None`), never an
exception. Hints are appended to the last user turn as `Hint: Wait...`."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

THINK_OPEN, THINK_CLOSE, ANSWER_OPEN, ANSWER_CLOSE = "<think>", "</think>", "<answer>", "</answer>"
HINT_PREFIX = "Wait..."
INVALID_ACTION = -99  # "no parsable action" in integer arrays and saved records
# Whitespace around the tags and the action means ASCII space, tab, CR and LF only (not Unicode separators).
WHITESPACE = " \t\r\n"
_WS = "[ \t\r\n]*"
COMPLETION_RE = re.compile(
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


def hint_suffix(hint: str | None) -> str:
    return f"\nHint: {hint}" if hint else ""


def with_hint(messages: list[dict[str, str]], hint: str | None) -> list[dict[str, str]]:
    """A copy of chat messages whose last (user) turn ends with the hint, as `render_prompt(..., hint)` writes it."""
    out = [dict(m) for m in messages]
    out[-1]["content"] += hint_suffix(hint)
    return out
