"""Teachers: who writes reasoning traces and "Wait..." hints (docs/method.md §5, §6.2, §6.6).

Two kinds behind one interface:
- `RuleTeacher`: built in, no network. Writes the step-by-step check of the rule hierarchy for a
  state, in the docs/method.md §3 grammar, ending in the right answer, and hints for wrong answers.
- `APITeacher`: any OpenAI-compatible endpoint (DeepSeek-R1, a vLLM or Ollama server), with bounded
  concurrency, timeouts, retries with backoff and an append-only on-disk cache keyed by request.

Reasoning styles:
- `digits` (for tiny models trained from scratch): each comparison is written as aligned digit
  pairs (T's digit, the threshold's digit), sign first, up to the first pair that differs, e.g.
  T=+25.3 against shi=+30.0 -> `shi ++ 23 < no`. The relation is then decided by the two digits just
  written, not by a long-range comparison (see the README for the measurements behind this choice).
- `words` (for pretrained models): the same checks in plain language, in a few phrasings chosen by
  seed so the student does not learn one string.
- `brief` (for pretrained models under a token budget: the Qwen recipe): T once, then each threshold in
  rule order with its comparison and yes/no, up to the rule that decides, e.g.
  `T=16.4: >=25.6 no, <=15.6 no, >22.6 no, <18.6 yes -> lower_band`. Under the real Qwen2.5 tokenizer a
  whole completion is about 47 tokens (words: about 95; benchmarks/qwen_tokens.py).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .rules import TABLE
from .ruletable import text as _t
from .ruletable.engine import condition_holds
from .states import draw_units
from .text import HINT_PREFIX, action_text

logger = logging.getLogger(__name__)
REASONING_STYLES = ("digits", "words", "brief")


def digit_pairs(a: int, b: int) -> tuple[str, str]:
    """(pairs, relation) of two tenths values, compared as a person does it, left to right (ruletable.text):
    (253, 300) -> ('++ 23', '<'), (253, 230) -> ('++ 22 53', '>'), (300, 300) -> ('++ 33 00 00', '='),
    (-63, -50) -> ('-- 00 65', '<')."""
    return _t.digit_pairs(a, b)


def digits_reasoning(s: dict[str, int], unit: str | None, table: Any = None) -> tuple[str, int]:
    """The rule table's `digits` lines for an integer state, and the expert action they end in."""
    lines, a, _ = _t.reasoning_lines(table or TABLE, s, unit, "digits")
    return "\n".join(lines), a


_WORD_TEMPLATES = (
    ("Check {rule}: is T = {T} {op} {name} = {thr}? {ans}.", "Inside the band; the previous action {prev} is "
     "{sign}, so {rule} applies."),
    ("{rule}: T {op} {name} means {T} {op} {thr}, which is {ans_l}.", "T lies between T_low and T_high and the "
     "last action was {prev} ({sign}): rule {rule}."),
    ("Rule {rule} needs T {op} {name}. Here {T} vs {thr}: {ans_l}.", "No band rule fired and a_prev = {prev} is "
     "{sign}, hence {rule}."),
)


def _words_reasoning(s: dict[str, int], unit: str | None, variant: int, table: Any = None) -> tuple[str, int]:
    from .ruletable.engine import label_scalar

    table = table or TABLE
    check_t, latch_t = _WORD_TEMPLATES[variant % len(_WORD_TEMPLATES)]
    lines = []
    tail = _t.prev_tail(table)
    action, i = label_scalar(table, s)
    rule = table.rules[i].name
    for r in table.rules[:tail]:
        c = r.when
        fires = bool(condition_holds(table, c, s))
        if c[0] == "cmp" and c[2][0] == "name" and c[3][0] == "name":
            reading, thr = c[2][1], c[3][1]
            lines.append(check_t.format(rule=r.name, T=_t.fmt_plain(s[reading], table.decimals_of(reading)), op=c[1],
                                        name=thr, thr=_t.fmt_plain(s[thr], table.decimals_of(thr)),
                                        ans="Yes" if fires else "No",
                                        ans_l="true" if fires else "false"))
        else:
            lines.append(f"Check {r.name}: {r.when_text}? {'Yes' if fires else 'No'}.")
        if fires:
            lines.append(f"So {r.name} decides.")
            return " ".join(lines), action
    prev = s["a_prev"]
    sign = "positive" if prev > 0 else ("negative" if prev < 0 else "zero")
    lines.append(latch_t.format(prev=_t.action_text(table, prev, unit), sign=sign, rule=rule))
    return " ".join(lines), action


def _brief_reasoning(s: dict[str, int], unit: str | None, table: Any = None) -> tuple[str, int]:
    lines, a, _ = _t.reasoning_lines(table or TABLE, s, unit, "brief")
    return lines[0], a


def format_completion(reasoning: str, action: int, unit: str | None, table: Any = None) -> str:
    return _t.format_completion(table or TABLE, reasoning, action, unit)


# the rules a unit-copy drill names: those before the closing rules over the previous action, with their actions
DRILL_RULES = {r.name: TABLE.value_of_action(r.then) for r in TABLE.rules[:_t.prev_tail(TABLE)] if r.then != "keep"}


def unit_copy_drills(n: int, seed: int = 0, pool_share: float = 0.7, rule_share: float = 0.0) -> list[dict[str, Any]]:
    """Short synthetic rows that drill copying a unit symbol (docs/method.md §8). Units come from the training pool
    (never F) or are Q. No teacher writes them and no state is labelled by them: they only warm the copy mechanism
    up before SFT on the teacher traces. Two kinds:
    - latch rows (1 - rule_share): the user turn is the end of a compact prompt (`prev=+2U unit=U`), the completion
      the latch line and the answer that repeat the previous action (the unit is copied from just before);
    - rule rows (rule_share): `prev=... unit=U` with any previous action (0 carries no unit), the completion a rule
      line (`yes safety_low`) and that rule's action in U, so the unit is copied from the prompt's `unit=` field
      across the reasoning, as after a safety or band rule of a real trace."""
    if not 0.0 <= rule_share <= 1.0:
        raise ValueError(f"rule_share={rule_share}; allowed: 0 <= rule_share <= 1")
    rng = np.random.default_rng([seed, 5151])
    units = draw_units(n, seed + 1, ["Q"], pool_share)
    prev = rng.choice([-2, -1, 1, 2], n)
    rule_rows = rng.random(n) < rule_share
    rule_names = list(DRILL_RULES)
    rules = rng.integers(0, len(rule_names), n)
    prev_any = rng.choice([-2, -1, 0, 1, 2], n)
    rows = []
    for u, a, is_rule, r, p in zip(units, prev, rule_rows, rules, prev_any):
        if is_rule:
            name = rule_names[int(r)]
            act = DRILL_RULES[name]
            prompt = f"prev={action_text(int(p), u)} unit={u}"
            completion = format_completion(f"yes {name}", act, u)
        else:
            act = action_text(int(a), u)
            prompt = f"prev={act} unit={u}"
            completion = format_completion(f"band prev {act}", int(a), u)
        rows.append({"prompt": [{"role": "user", "content": prompt}],
                     "completion": [{"role": "assistant", "content": completion}]})
    return rows


# --------------------------------------------------------------------------------------------
# Hints
# --------------------------------------------------------------------------------------------
def leaks_answer(hint: str, truth: int, unit: str | None, table: Any = None) -> bool:
    """A hint leaks when it contains the ground-truth action as a token, or says what the answer is."""
    if table is not None and table is not TABLE:
        return _t.leaks_answer(table, hint, truth, unit)
    if re.search(r"answer\s+is|correct\s+(action|answer)\s+is|you\s+should\s+(answer|output)", hint, re.I):
        return True
    text = action_text(truth, unit)
    if truth == 0:
        pat = r"(?<![\w.+\-])0(?![\w.])"
    else:
        pat = r"(?<![\w+\-])" + re.escape(text) + r"(?!\w)"
    return re.search(pat, hint) is not None


# each rule's hints, from the table (rules[].hints)
_HINT_TEMPLATES = {r.name: r.hints for r in TABLE.rules}


# a hinted completion's first reasoning line names the hint's rule: `Wait upper_band`. One token in the tiny
# tokenizer; `hint` was `hin` + `t`, a letter token whose input vector SFT deals out anew each step (unit symbols,
# `symbol_embeddings: shuffled`), and the agent miswrote it (`hinR`, `hinf`)
HINT_LINE = "Wait"
# what a hinted training row's completion is (traces.hinted_completion, grpo.hinted_completion):
# same: the unhinted completion; acknowledge: `Wait <rule>`, then the rules' lines; follow: `Wait <rule>` alone
HINTED_COMPLETIONS = ("same", "acknowledge", "follow")


def check_hinted_completion(mode: str) -> str:
    """`mode` if it is one of HINTED_COMPLETIONS, else a ValueError naming the field and the allowed values."""
    if mode not in HINTED_COMPLETIONS:
        raise ValueError(f"hinted_completion={mode!r}; allowed: {list(HINTED_COMPLETIONS)}")
    return mode


def hinted_reasoning(reasoning: str, rule: str, mode: str, table: Any = None) -> str:
    """The reasoning a hinted prompt's answer writes under `mode` (HINTED_COMPLETIONS), from the unhinted one."""
    if check_hinted_completion(mode) == "same":
        return reasoning
    names = (table or TABLE).rule_names
    if rule not in names:
        raise ValueError(f"hint line rule={rule!r}; allowed: {list(names)}")
    return f"{HINT_LINE} {rule}" + (f"\n{reasoning.strip()}" if mode == "acknowledge" else "")


def with_hint_line(completion: str, rule: str, mode: str = "acknowledge", table: Any = None) -> str:
    """The completion with `Wait <rule>` (HINT_LINE) as the first line of its reasoning (under `follow`, its only
    line): the agent says which rule the hint points at, so what a hint says reaches the answer (docs/method.md
    §5)."""
    head, sep, rest = completion.partition("<think>")
    body, sep2, tail = rest.partition("</think>")
    if not sep or not sep2:
        raise ValueError("hint line: the completion has no <think> block to open with the hint's rule")
    return f"{head}<think>\n{hinted_reasoning(body.strip(), rule, mode, table)}\n</think>{tail}"


def with_wrong_rules(rows: Sequence[dict[str, Any]], seed: int, table: Any = None) -> list[dict[str, Any]]:
    """The rows, each with the `wrong_rule` a uniformly drawn wrong action points at (`rule_of_action`; None when
    several rules take it), as a failure's hint gets it ("It is not X.")."""
    table = table or TABLE
    actions = sorted(table.action_values)
    rng = np.random.default_rng(seed)
    out = []
    for r in rows:
        wrong = [a for a in actions if a != int(r["expert_action"])]
        out.append({**r, "wrong_rule": _t.rule_of_action(table, int(wrong[int(rng.integers(len(wrong)))]))})
    return out


def rule_hint(rule: str, wrong_rule: str | None, variant: int = 0, table: Any = None) -> str:
    """A hint that names the overlooked boundary or rule; never the action (the table's hints for the rule)."""
    return _t.rule_hint(table or TABLE, rule, wrong_rule, variant)


# --------------------------------------------------------------------------------------------
# Teacher interface
# --------------------------------------------------------------------------------------------
class Teacher(Protocol):
    name: str

    def traces(self, rows: Sequence[dict[str, Any]], seed: int = 0) -> list[str | None]: ...

    def hints(self, failures: Sequence[dict[str, Any]], seed: int = 0) -> list[str | None]: ...


@dataclass
class RuleTeacher:
    """The built-in teacher: exact, instant, no network."""

    style: str = "digits"
    name: str = "rule"
    table: Any = None  # the rule table (None: the default, rules/thermal.yaml)

    def __post_init__(self) -> None:
        if self.style not in REASONING_STYLES:
            raise ValueError(f"teacher reasoning style={self.style!r}; allowed: {list(REASONING_STYLES)}")
        self.table = self.table or TABLE

    def trace(self, row: dict[str, Any], variant: int = 0) -> str:
        from .ruletable.rows import state_of as table_state
        from .ruletable.rows import unit_of

        s, unit = table_state(self.table, row), unit_of(self.table, row)
        if self.style == "digits":
            reasoning, a = digits_reasoning(s, unit, self.table)
        elif self.style == "brief":
            reasoning, a = _brief_reasoning(s, unit, self.table)
        else:
            reasoning, a = _words_reasoning(s, unit, variant, self.table)
        return format_completion(reasoning, a, unit, self.table)

    def traces(self, rows: Sequence[dict[str, Any]], seed: int = 0) -> list[str | None]:
        variants = np.random.default_rng(seed).integers(0, len(_WORD_TEMPLATES), len(rows))
        return [self.trace(r, int(v)) for r, v in zip(rows, variants)]

    def hint(self, failure: dict[str, Any], variant: int = 0) -> str:
        from .ruletable.rows import expert_of as table_expert

        _, rule = table_expert(self.table, failure)
        return rule_hint(rule, failure.get("wrong_rule"), variant, self.table)

    def hints(self, failures: Sequence[dict[str, Any]], seed: int = 0) -> list[str | None]:
        variants = np.random.default_rng(seed).integers(0, 2, len(failures))
        return [self.hint(f, int(v)) for f, v in zip(failures, variants)]


def make_teacher(kind: str, style: str = "digits", api: Any = None, table: Any = None) -> Teacher:
    """`api`: an `api_teacher.APITeacherConfig` (kind 'api'; its defaults when None). `table`: the rule table."""
    if kind == "rule":
        return RuleTeacher(style=style, table=table)
    if kind == "api":
        from .api_teacher import APITeacher, APITeacherConfig

        return APITeacher(api or APITeacherConfig(), table=table)
    raise ValueError(f"teacher={kind!r}; allowed: ['rule', 'api']")


def hint_ok(hint: str | None, truth: int, unit: str | None, table: Any = None) -> bool:
    return bool(hint) and hint.startswith(HINT_PREFIX) and not leaks_answer(hint, truth, unit, table)
