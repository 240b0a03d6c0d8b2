"""What a rule table's agent reads and writes: prompts, action texts, the answer parser, the rule teacher's
reasoning lines and hints, all derived from the table.

- compact prompt: `T=+025.3 lo=+023.0 ... prev=+Q unit=Q`: every shown number (readings, then thresholds, by
  their short names) signed and zero-padded to one width, the previous action, the unit symbol.
- full prompt: a system turn stating the table's rules in words, and the state in plain numbers.
- `digits` reasoning: one line per rule in priority order, up to the first that fires. A comparison is written as
  aligned digit pairs (A's digit, B's digit), sign pair first, up to the first pair that differs, then the
  relation, e.g. `shi ++ 23 < no`; the rules over the previous action alone at the end share one line
  (`reasoning.prev_line`).
- `brief` reasoning: the readings once, then each rule's comparison with the threshold's value and yes/no.
"""

from __future__ import annotations

import itertools
import re
from typing import Any

import numpy as np

from .cache import per_table
from .engine import holds_scalar, label_scalar, thresholds
from .expr import comparisons
from .grammar import COMPLETION_RE, HINT_PREFIX, WHITESPACE, ParsedCompletion, completion_text, hint_suffix
from .schema import KEEP, PREV, RuleTable

_UNIT_OK = re.compile(r"\A[A-Za-z][A-Za-z_]*\Z")


# ------------------------------------------------------------------------------------------------
# actions
# ------------------------------------------------------------------------------------------------
def action_text(table: RuleTable, value: int, unit: str | None = None) -> str:
    a = table.action_of_value(value)
    return a.text.replace("{unit}", unit or table.unit or "")


def action_texts(table: RuleTable, unit: str | None = None) -> list[str]:
    return [action_text(table, a.value, unit) for a in table.actions]


def parse_action_text(table: RuleTable, s: Any, unit: str | None = None) -> int | None:
    """An answer's action value; anything that is not exactly one action's text (in `unit`) -> None."""
    u = (table.unit if unit is None else unit) or ""
    if not isinstance(s, str) or (table.unit is not None and not _UNIT_OK.match(u)):
        return None
    s = s.strip(WHITESPACE)
    for a in table.actions:
        if a.text.replace("{unit}", u) == s:
            return a.value
    return None


def parse_completion(table: RuleTable, completion: Any, unit: str | None = None) -> ParsedCompletion:
    """`<think>...</think><answer>ACTION</answer>`, strict and total: never raises."""
    try:
        text = completion_text(completion)
        m = COMPLETION_RE.match(text) if text is not None else None
        if m is None:
            return ParsedCompletion(None, None, None, False)
        answer = m.group("answer")
        return ParsedCompletion(parse_action_text(table, answer, unit), m.group("think"), answer,
                                m.group("think") is not None)
    except Exception:  # totality is the contract
        return ParsedCompletion(None, None, None, False)


def answer_grammar(table: RuleTable, unit: str | None = None) -> str:
    return f"<think> reasoning </think> <answer>ACTION</answer>, ACTION one of: {', '.join(action_texts(table, unit))}"


# ------------------------------------------------------------------------------------------------
# numbers as shown
# ------------------------------------------------------------------------------------------------
def fmt_signed(v: int, width: int, decimals: int) -> str:
    """Fixed-width signed number from an integer count of decimals: (74, 3, 1) -> '+007.4'."""
    v = int(v)
    sign = "-" if v < 0 else "+"
    if decimals == 0:
        return f"{sign}{abs(v):0{width}d}"
    q, r = divmod(abs(v), 10 ** decimals)
    return f"{sign}{q:0{width}d}.{r:0{decimals}d}"


def fmt_plain(v: int, decimals: int) -> str:
    v = int(v)
    if decimals == 0:
        return str(v)
    q, r = divmod(abs(v), 10 ** decimals)
    return f"{'-' if v < 0 else ''}{q}.{r:0{decimals}d}"


def threshold_extremes(table: RuleTable) -> dict[str, tuple[int, int]]:
    """(min, max) of each threshold over the corners of the params' declared box (formulas are linear in each)."""
    if not table.params:
        corners = [{}]
    else:
        corners = [dict(zip([p.name for p in table.params], c)) for c in
                   itertools.product(*[(p.range[0], p.range[1]) for p in table.params])]
    from .engine import params_scaled

    vals = [thresholds(table, params_scaled(table, c)) for c in corners]
    return {t.name: (min(int(v[t.name]) for v in vals), max(int(v[t.name]) for v in vals)) for t in table.thresholds}


@per_table
def compact_width(table: RuleTable) -> int:
    """Integer digits of every number in a compact prompt: enough for every declared reading and threshold."""
    biggest = [max(abs(q.range[0]), abs(q.range[1])) for q in table.readings]
    for t in table.thresholds:
        lo, hi = threshold_extremes(table)[t.name]
        biggest.append(max(abs(lo), abs(hi)) / t.scale)
    return max(1, max(len(str(int(b))) for b in biggest))


# ------------------------------------------------------------------------------------------------
# prompts
# ------------------------------------------------------------------------------------------------
def _shown(table: RuleTable, state: dict[str, Any]) -> list[tuple[str, str, int, int]]:
    """(name, short, value, decimals) of each number a prompt shows."""
    out = [(q.name, q.short, int(state[q.name]), q.decimals) for q in table.readings]
    return out + [(t.name, t.short, int(state[t.name]), t.decimals) for t in table.thresholds]


def compact_user(table: RuleTable, state: dict[str, Any], unit: str | None = None, width: int | None = None) -> str:
    w = compact_width(table) if width is None else width
    parts = [f"{short}={fmt_signed(v, w, d)}" for _, short, v, d in _shown(table, state)]
    parts.append(f"{PREV}={action_text(table, state['a_prev'], unit)}")
    if table.unit is not None:
        parts.append(f"unit={unit or table.unit}")
    return " ".join(parts)


def rule_in_words(table: RuleTable, i: int, unit: str | None) -> str:
    r = table.rules[i]
    says = r.says or (f"if {r.when_text}" if r.when is not None else "otherwise")
    act = "the previous action again" if r.then == KEEP else action_text(table, table.value_of_action(r.then), unit)
    return f"{i + 1}. {r.name}: {says}, answer {act}."


def full_system(table: RuleTable, unit: str | None = None) -> str:
    u = unit or table.unit or ""
    lines = [table.description.replace("{unit}", u) if table.description else
             f"You are the action agent of the {table.name} controller. Each step you read "
             f"{', '.join(q.name for q in table.readings)} and choose an action."]
    lines.append("Apply the rules in this priority order; the first rule that matches decides:")
    lines += [rule_in_words(table, i, unit) for i in range(len(table.rules))]
    lines.append("Compare the numbers exactly as written. Think step by step inside <think> </think>, then give only "
                 f"the action inside <answer> </answer>, one of: {', '.join(action_texts(table, unit))}.")
    return "\n".join(lines)


def full_user(table: RuleTable, state: dict[str, Any], unit: str | None = None) -> str:
    readings = [f"{q.name} = {fmt_plain(state[q.name], q.decimals)}" + (f" {q.unit}" if q.unit else "")
                for q in table.readings]
    text = f"State: {'; '.join(readings)}; previous action = {action_text(table, state['a_prev'], unit)}.\n"
    if table.thresholds:
        units = {t.unit for t in table.thresholds}
        one = len(units) == 1 and "" not in units
        items = [f"{t.name} = {fmt_plain(state[t.name], t.decimals)}" + ("" if one or not t.unit else f" {t.unit}")
                 for t in table.thresholds]
        text += f"Requirement: {', '.join(items)}" + (f" ({units.pop()})" if one else "") + ".\n"
    return text + "Which action now?"


def render_prompt(table: RuleTable, state: dict[str, Any], unit: str | None = None, style: str = "compact",
                  hint: str | None = None) -> list[dict[str, str]]:
    if style == "compact":
        return [{"role": "user", "content": compact_user(table, state, unit) + hint_suffix(hint)}]
    if style == "full":
        return [{"role": "system", "content": full_system(table, unit)},
                {"role": "user", "content": full_user(table, state, unit) + hint_suffix(hint)}]
    raise ValueError(f"prompt style={style!r}; allowed: ['compact', 'full']")


def unit_of_prompt(table: RuleTable, messages: Any) -> str | None:
    """The unit symbol a prompt asks for (compact: `unit=X`; full: read back from its list of answers)."""
    if table.unit is None:
        return None
    text = messages if isinstance(messages, str) else "\n".join(m.get("content", "") for m in messages)
    m = re.search(r"unit=([A-Za-z_]+)", text)
    if m:
        return m.group(1)
    m = re.search(r"one of: (.*)\.", text)
    items = m.group(1).split(", ") if m else []
    m = re.search(r"previous action = ([^\s;.]+)", text)
    items += [m.group(1)] if m else []
    for item in items:
        for a in table.actions:
            if "{unit}" in a.text:
                pat = re.escape(a.text).replace(re.escape("{unit}"), "([A-Za-z_]+)")
                mm = re.fullmatch(pat, item)
                if mm:
                    return mm.group(1)
    return None


# ------------------------------------------------------------------------------------------------
# the rule teacher's reasoning
# ------------------------------------------------------------------------------------------------
def digit_pairs(a: int, b: int, min_digits: int = 3) -> tuple[str, str]:
    """(pairs, relation) of two integer values, compared left to right as a person does:
    (253, 300) -> ('++ 23', '<'), (253, 230) -> ('++ 22 53', '>'), (-63, -50) -> ('-- 00 65', '<')."""
    sa, sb = ("-" if a < 0 else "+"), ("-" if b < 0 else "+")
    if sa != sb:
        return sa + sb, (">" if sa == "+" else "<")
    da, db = f"{abs(a):0{min_digits}d}", f"{abs(b):0{min_digits}d}"
    w = max(len(da), len(db))
    da, db = da.zfill(w), db.zfill(w)
    pairs = [sa + sb]
    for x, y in zip(da, db):
        pairs.append(x + y)
        if x != y:
            bigger = x > y if sa == "+" else x < y
            return " ".join(pairs), (">" if bigger else "<")
    return " ".join(pairs), "="


@per_table
def pair_widths(table: RuleTable) -> dict[str, int]:
    """Per reading and threshold, the digits of its largest magnitude (integer counts) over the declared ranges:
    H 0-100 % -> 4 (100.0 is 1000 tenths), T -10-50 degC -> 3. With `reasoning: {full_width_pairs: true}` a
    comparison's digit pairs run over the widest of its two operands, leading zeros included, so 10.0 against
    88.8 (`00 18`) and 100.0 against 88.8 (`10`) are paired in the same positions, as the prompt shows them."""
    out = {q.name: len(str(int(round(max(abs(q.range[0]), abs(q.range[1])) * q.scale)))) for q in table.readings}
    out.update({name: len(str(max(abs(lo), abs(hi)))) for name, (lo, hi) in threshold_extremes(table).items()})
    return out


def _names_of(node: Any) -> list[str]:
    return [node[1]] if node[0] == "name" else _names_of(node[1]) if node[0] == "neg" else []


def prev_tail(table: RuleTable) -> int:
    """Index of the first rule of the closing run of rules over the previous action alone (the last rule included)."""
    i = len(table.rules) - 1
    while i > 0 and table.rules[i - 1].when is not None and all(
            _mentions_prev(c) for c in comparisons(table.rules[i - 1].when)):
        i -= 1
    return i


def _mentions_prev(c: Any) -> bool:
    return c[0] == "in" or (("name", PREV) in (c[2], c[3]))


def _eval_lines(table: RuleTable, node: Any, s: dict[str, Any], seg) -> tuple[bool, list[str]]:
    """A condition's value and the segments written for the comparisons evaluated (and/or short-circuit)."""
    kind = node[0]
    if kind in ("cmp", "in"):
        return holds_scalar(table, node, s), [seg(node)]
    if kind == "not":
        v, parts = _eval_lines(table, node[1], s, seg)
        return (not v), parts
    a, pa = _eval_lines(table, node[1], s, seg)
    if (kind == "and" and not a) or (kind == "or" and a):
        return a, pa
    b, pb = _eval_lines(table, node[2], s, seg)
    return b, pa + pb


def _operand_value(table: RuleTable, node: Any, s: dict[str, Any]) -> int:
    return -_operand_value(table, node[1], s) if node[0] == "neg" else int(s[node[1]])


def _label(table: RuleTable, node: Any) -> str:
    return table.short_of(node[1]) if node[0] == "name" else "?"


def reasoning_lines(table: RuleTable, state: dict[str, Any], unit: str | None = None, style: str = "digits",
                    min_digits: int = 3) -> tuple[list[str], int, str]:
    """(reasoning lines, expert action value, rule name) of one integer state."""
    one_reading = len(table.readings) == 1
    prev_text = action_text(table, state["a_prev"], unit)
    tail = prev_tail(table)
    action, i = label_scalar(table, state)
    rule = table.rules[i].name

    widths = pair_widths(table) if table.reasoning.get("full_width_pairs") in (True, "True", "true") else {}

    def seg_digits(c: Any) -> str:
        if _mentions_prev(c):
            return f"{PREV} {prev_text}"
        _, op, a, b = c
        digits = max([min_digits] + [widths.get(n, 0) for n in _names_of(a) + _names_of(b)])
        pairs, rel = digit_pairs(_operand_value(table, a, state), _operand_value(table, b, state), digits)
        names = [x for x in (a, b) if not (one_reading and x == ("name", table.readings[0].name))]
        return f"{' '.join(_label(table, x) for x in names)} {pairs} {rel}"

    def seg_brief(c: Any) -> str:
        if _mentions_prev(c):
            return f"{PREV} {prev_text}"
        _, op, a, b = c
        left = "" if one_reading and a == ("name", table.readings[0].name) else _label(table, a)
        bq = table.decimals_of(b[1]) if b[0] == "name" else 0
        return f"{left}{op}{fmt_plain(_operand_value(table, b, state), bq)}"

    seg = seg_digits if style == "digits" else seg_brief
    skip = table.reasoning.get("skip_repeated") in (True, "True", "true")
    lines: list[str] = []
    from_tail = False
    for i, r in enumerate(table.rules):
        if i >= tail:
            key = "prev_line" if style == "digits" else "brief_prev_line"
            default = "prev {prev} {rule}" if style == "digits" else "previous {prev} -> {rule}"
            tmpl = table.reasoning.get(key, default) if tail < len(table.rules) - 1 else "{rule}"
            lines.append(tmpl.format(prev=prev_text, rule=rule))
            from_tail = True
            break
        fires, parts = _eval_lines(table, r.when, state, seg)
        line = " ".join(parts) + (f" yes {r.name}" if style == "digits" and fires else " yes" if fires else " no")
        if skip and not fires and line in lines:
            # a rule that fails on a comparison already written (`T hi ... no` of hot_dry, then of hot) adds nothing
            continue
        lines.append(line)
        if fires:
            if style == "brief":
                lines[-1] += f" -> {r.name}"
            break
    if style == "brief":
        head = " ".join(f"{q.short}={fmt_plain(state[q.name], q.decimals)}" for q in table.readings)
        body = ", ".join(lines[:-1]) + " -> " + lines[-1] if from_tail else ", ".join(lines)
        return [f"{head}: {body}"], action, rule
    return lines, action, rule


def format_completion(table: RuleTable, reasoning: str, action: int, unit: str | None = None) -> str:
    return f"<think>\n{reasoning}\n</think>\n<answer>{action_text(table, action, unit)}</answer>"


def teacher_trace(table: RuleTable, state: dict[str, Any], unit: str | None = None, style: str = "digits") -> str:
    lines, action, _ = reasoning_lines(table, state, unit, style)
    return format_completion(table, "\n".join(lines), action, unit)


# ------------------------------------------------------------------------------------------------
# hints
# ------------------------------------------------------------------------------------------------
def rule_hint(table: RuleTable, rule: str, wrong_rule: str | None = None, variant: int = 0) -> str:
    """A hint that names the overlooked rule's check; never the action. The table's own hints, else one made from
    the rule's condition."""
    r = table.rule(rule)
    hints = r.hints or ((f"{HINT_PREFIX} check {r.when_text} again before the later rules.",) if r.when is not None
                        else (f"{HINT_PREFIX} no earlier rule holds here; which rule is left?",))
    h = hints[variant % len(hints)]
    if wrong_rule and wrong_rule != rule and wrong_rule in table.rule_names:
        h += f" It is not {wrong_rule}."
    return h


def rule_of_action(table: RuleTable, value: int | None) -> str | None:
    """The one rule that takes this action (a wrong answer's likely rule), None when several or none do."""
    if value is None:
        return None
    cands = [r.name for r in table.rules if r.then != KEEP and table.value_of_action(r.then) == int(value)]
    return cands[0] if len(cands) == 1 else None


def leaks_answer(table: RuleTable, hint: str, truth: int, unit: str | None = None) -> bool:
    if re.search(r"answer\s+is|correct\s+(action|answer)\s+is|you\s+should\s+(answer|output)", hint, re.I):
        return True
    text = action_text(table, truth, unit)
    if text == "0":
        pat = r"(?<![\w.+\-])0(?![\w.])"
    else:
        pat = r"(?<![\w+\-])" + re.escape(text) + r"(?!\w)"
    return re.search(pat, hint) is not None


def states_from_columns(table: RuleTable, cols: dict[str, Any]) -> list[dict[str, int]]:
    """Integer states from dataset columns (one-decimal floats as shown)."""
    n = len(cols["a_prev"])
    ints = {q.name: np.rint(np.asarray(cols[q.name], dtype=np.float64) * q.scale).astype(np.int64)
            for q in (*table.readings, *table.thresholds)}
    prev = np.asarray(cols["a_prev"], dtype=np.int64)
    return [{**{k: int(v[i]) for k, v in ints.items()}, "a_prev": int(prev[i])} for i in range(n)]
