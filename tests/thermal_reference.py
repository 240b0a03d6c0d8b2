"""The thermal controller as it was written in code before it became rules/thermal.yaml: prompts, the rule
teacher's digits/brief reasoning, hints and reward cases, frozen here so the table's output is checked against an
independent implementation (tests/test_ruletable.py)."""

from __future__ import annotations

from typing import Any

import numpy as np
from reference import reference_rule


def action_text(a: int, unit: str = "Q") -> str:
    a = int(a)
    if a not in (-2, -1, 0, 1, 2):
        raise ValueError(f"action={a!r}; allowed: -2, -1, 0, 1, 2")
    if a == 0:
        return "0"
    return ("+" if a > 0 else "-") + ("2" if abs(a) == 2 else "") + unit


def action_texts(unit: str = "Q") -> list[str]:
    return [action_text(a, unit) for a in (-2, -1, 0, 1, 2)]



COMPACT_WIDTH = 3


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
                 + (f"\nHint: {hint}" if hint else "")}]
    if style == "full":
        system = FULL_SYSTEM.format(u=unit, choices=", ".join(action_texts(unit)))
        user = _full_user(T, T_low, T_high, T_safe_low, T_safe_high, a_prev, unit) + (f"\nHint: {hint}" if hint else "")
        return [{"role": "system", "content": system}, {"role": "user", "content": user}]
    raise ValueError(f"prompt style={style!r}")



CHECKS = (
    ("T_safe_high", "shi", ">=", "safety_high"),
    ("T_safe_low", "slo", "<=", "safety_low"),
    ("T_high", "hi", ">", "upper_band"),
    ("T_low", "lo", "<", "lower_band"),
)


def _relation(a: int, b: int) -> str:
    return ">" if a > b else ("<" if a < b else "=")


def _holds(rel: str, op: str) -> bool:
    return {">=": rel in (">", "="), "<=": rel in ("<", "="), ">": rel == ">", "<": rel == "<"}[op]


def digit_pairs(a: int, b: int) -> tuple[str, str]:
    """(pairs, relation) of two tenths values, compared as a person does it, left to right.

    The sign pair comes first, then aligned digit pairs (a's digit, b's digit) up to the first pair
    that differs; that pair alone decides, so the relation is a local comparison of two adjacent
    digits, reversed when both numbers are negative (the sign pair starts the line):
    (253, 300) -> ('++ 23', '<'), (253, 230) -> ('++ 22 53', '>'), (300, 300) -> ('++ 33 00 00', '='),
    (-63, -50) -> ('-- 00 65', '<').
    """
    sa, sb = ("-" if a < 0 else "+"), ("-" if b < 0 else "+")
    if sa != sb:
        return sa + sb, (">" if sa == "+" else "<")
    da, db = f"{abs(a):03d}", f"{abs(b):03d}"
    w = max(len(da), len(db))
    da, db = da.zfill(w), db.zfill(w)
    pairs = [sa + sb]
    for x, y in zip(da, db):
        pairs.append(x + y)
        if x != y:
            bigger = x > y if sa == "+" else x < y
            return " ".join(pairs), (">" if bigger else "<")
    return " ".join(pairs), "="


def _digits_reasoning(s: dict[str, int], unit: str) -> tuple[str, int]:
    lines = []
    for key, short, op, rule in CHECKS:
        pairs, rel = digit_pairs(s["T"], s[key])
        assert rel == _relation(s["T"], s[key])
        fires = _holds(rel, op)
        lines.append(f"{short} {pairs} {rel} {'yes ' + rule if fires else 'no'}")
        if fires:
            a = _expert(s)
            return "\n".join(lines), a
    prev = s["a_prev"]
    rule = "latch_heat" if prev > 0 else ("latch_cool" if prev < 0 else "default")
    lines.append(f"band prev {action_text(prev, unit)} {rule}")
    return "\n".join(lines), _expert(s)



def _brief_reasoning(s: dict[str, int], unit: str) -> tuple[str, int]:
    parts = []
    for key, _, op, rule in CHECKS:
        fires = _holds(_relation(s["T"], s[key]), op)
        parts.append(f"{op}{fmt_plain(s[key])} {'yes' if fires else 'no'}")
        if fires:
            return f"T={fmt_plain(s['T'])}: {', '.join(parts)} -> {rule}", _expert(s)
    prev = s["a_prev"]
    rule = "latch_heat" if prev > 0 else ("latch_cool" if prev < 0 else "default")
    return (f"T={fmt_plain(s['T'])}: {', '.join(parts)} -> in band, previous {action_text(prev, unit)} -> {rule}",
            _expert(s))



_HINT_TEMPLATES = {
    "safety_high": ("Wait... compare T with the upper safety limit shi again, digit by digit.",
                    "Wait... is T at or above T_safe_high? Check that limit before any band rule."),
    "safety_low": ("Wait... compare T with the lower safety limit slo again, digit by digit.",
                   "Wait... is T at or below T_safe_low? The safety rules come first."),
    "upper_band": ("Wait... T is below shi but look again at T against hi.",
                   "Wait... re-check T against the upper band edge T_high."),
    "lower_band": ("Wait... T is above slo but look again at T against lo.",
                   "Wait... re-check T against the lower band edge T_low."),
    "latch_heat": ("Wait... T is inside the band; the previous action was heating, and the latch keeps it.",
                   "Wait... no band edge is crossed, so look at the sign of the previous action."),
    "latch_cool": ("Wait... T is inside the band; the previous action was cooling, and the latch keeps it.",
                   "Wait... no band edge is crossed, so look at the sign of the previous action."),
    "default": ("Wait... T is inside the band and nothing was running before; which rule is left?",
                "Wait... no edge is crossed and the previous action did not heat or cool."),
}
CASES: tuple[str, ...] = ("correct", "latch_early_exit", "polarity_inversion", "invalid", "other")



def classify(pred: Any, truth: Any, rule: Any) -> np.ndarray:
    """Index into CASES per completion. `pred` uses -99 (or None) for unparsable answers."""
    pred = np.asarray([-99 if p is None else p for p in np.atleast_1d(pred).tolist()], dtype=np.int64)
    truth = np.atleast_1d(np.asarray(truth, dtype=np.int64))
    rule = np.atleast_1d(np.asarray(rule, dtype=object))
    is_latch = np.isin(rule, list(("latch_heat", "latch_cool")))
    invalid = pred == -99
    correct = ~invalid & (pred == truth)
    latch_exit = ~invalid & ~correct & is_latch & (pred == 0)
    polarity = ~invalid & ~correct & (np.sign(pred) == -np.sign(truth)) & (np.sign(truth) != 0)
    return np.select([correct, invalid, latch_exit, polarity], [0, 3, 1, 2], default=4).astype(np.int64)




def format_completion(reasoning: str, action: int, unit: str) -> str:
    return f"<think>\n{reasoning}\n</think>\n<answer>{action_text(action, unit)}</answer>"


def trace(s: dict[str, int], unit: str, style: str) -> str:
    reasoning, a = (_digits_reasoning if style == "digits" else _brief_reasoning)(s, unit)
    return format_completion(reasoning, a, unit)


def rule_hint(rule: str, wrong_rule: str | None, variant: int = 0) -> str:
    t = _HINT_TEMPLATES[rule]
    h = t[variant % len(t)]
    if wrong_rule and wrong_rule != rule and wrong_rule in _HINT_TEMPLATES:
        h += f" It is not {wrong_rule}."
    return h


def _expert(s: dict[str, int]) -> int:
    return reference_rule(*(s[k] / 10 for k in ("T", "T_low", "T_high", "T_safe_low", "T_safe_high")), s["a_prev"])[0]
