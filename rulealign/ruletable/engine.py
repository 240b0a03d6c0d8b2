"""A rule table's labels: thresholds from spec parameters, and the first rule that fires, vectorized.

Every number is held as an integer count of its shown decimals (a reading with one decimal, 25.3, is 253),
and the labels are computed from those shown values, so a perfect reader of the prompt can be exactly right.
A state is a dict of integer arrays: each reading and threshold (and param, where known), and `a_prev`
(the previous action's value).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np

from .cache import per_table
from .expr import comparisons
from .schema import KEEP, PREV, RuleTable

MAX_ABS_VALUE = 1e6


def to_scaled(x: Any, decimals: int) -> np.ndarray:
    """Values rounded to `decimals` as shown, as integers (round half to even, as numpy's rint)."""
    a = np.asarray(x, dtype=np.float64)
    if a.size and not (np.isfinite(a).all() and np.abs(a).max() <= MAX_ABS_VALUE):
        bad = a.flat[int(np.flatnonzero(~(np.isfinite(a) & (np.abs(a) <= MAX_ABS_VALUE)))[0])]
        raise ValueError(f"value {bad!r}; allowed: a finite number of magnitude <= {MAX_ABS_VALUE:g}")
    return np.rint(a * 10.0 ** decimals).astype(np.int64)


def _rational(table: RuleTable, node: Any, params: dict[str, np.ndarray]) -> tuple[Any, int]:
    """(numerator, denominator) of a formula, exactly: params enter as their shown values."""
    kind = node[0]
    if kind == "num":
        f = Fraction(repr(node[1])).limit_denominator(10**6)
        return np.int64(f.numerator), f.denominator
    if kind == "name":
        return np.asarray(params[node[1]], dtype=np.int64), table.param(node[1]).scale
    if kind == "neg":
        n, d = _rational(table, node[1], params)
        return -n, d
    (a, da), (b, db) = _rational(table, node[1], params), _rational(table, node[2], params)
    if kind in "+-":
        den = da * db // math.gcd(da, db)
        a, b = a * (den // da), b * (den // db)
        return (a + b if kind == "+" else a - b), den
    if kind == "*":
        return a * b, da * db
    if kind == "/":
        if np.ndim(b) or not int(b):
            raise ValueError("a threshold formula divides by a parameter or by zero; divide by a nonzero number")
        num, den = a * db, da * int(b)
        return (num if den > 0 else -num), abs(den)
    raise ValueError(f"formula node {kind!r}")


def _round_half_even(num: np.ndarray, den: int) -> np.ndarray:
    q, r = np.divmod(num, den)
    up = (2 * r > den) | ((2 * r == den) & (q % 2 == 1))
    return (q + up).astype(np.int64)


def thresholds(table: RuleTable, params: dict[str, Any]) -> dict[str, np.ndarray]:
    """Each threshold, in integer counts of its decimals, from params in integer counts of theirs."""
    out = {}
    for t in table.thresholds:
        num, den = _rational(table, t.formula, params)
        out[t.name] = _round_half_even(np.asarray(num, dtype=np.int64) * t.scale, den)
    return out


def params_scaled(table: RuleTable, values: dict[str, Any]) -> dict[str, np.ndarray]:
    """Spec parameters (floats) as integer counts of their decimals."""
    missing = [p.name for p in table.params if p.name not in values]
    if missing:
        raise ValueError(f"rule table {table.name}: spec parameter {missing[0]!r} is missing; "
                         f"the table's params: {[p.name for p in table.params]}")
    return {p.name: to_scaled(values[p.name], p.decimals) for p in table.params}


def _side(table: RuleTable, node: Any, s: dict[str, Any], prev_side: bool) -> Any:
    kind = node[0]
    if kind == "name":
        if node[1] == PREV:
            return np.asarray(s["a_prev"], dtype=np.int64)
        if prev_side and node[1] in {a.name for a in table.actions}:
            return np.int64(table.value_of_action(node[1]))
        return np.asarray(s[node[1]], dtype=np.int64)
    if kind == "num":
        return np.int64(round(node[1])) if prev_side else node[1]
    if kind == "neg":
        return -_side(table, node[1], s, prev_side)
    raise ValueError(f"operand {node!r}")


_CMP = {"<": np.less, "<=": np.less_equal, ">": np.greater, ">=": np.greater_equal, "==": np.equal,
        "!=": np.not_equal}


def _is_prev(node: Any) -> bool:
    return node == ("name", PREV)


def comparison_holds(table: RuleTable, c: Any, s: dict[str, Any]) -> np.ndarray:
    if c[0] == "in":
        vals = [table.value_of_action(x) for x in c[2]]
        return np.isin(np.asarray(s["a_prev"], dtype=np.int64), vals)
    _, op, a, b = c
    prev_side = _is_prev(a) or _is_prev(b)
    return _CMP[op](_side(table, a, s, prev_side), _side(table, b, s, prev_side))


def condition_holds(table: RuleTable, node: Any, s: dict[str, Any]) -> np.ndarray:
    kind = node[0]
    if kind in ("cmp", "in"):
        return np.asarray(comparison_holds(table, node, s), dtype=bool)
    if kind == "not":
        return ~condition_holds(table, node[1], s)
    a, b = condition_holds(table, node[1], s), condition_holds(table, node[2], s)
    return (a & b) if kind == "and" else (a | b)


def rule_index(table: RuleTable, s: dict[str, Any]) -> np.ndarray:
    """Index into table.rules of the first rule that fires, per state."""
    n = np.shape(np.asarray(s["a_prev"]))
    conds = [np.broadcast_to(condition_holds(table, r.when, s), n) for r in table.rules[:-1]]
    return np.select(conds, np.arange(len(conds)), default=len(table.rules) - 1).astype(np.int64)


def label(table: RuleTable, s: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(expert action value, rule index) per state."""
    idx = rule_index(table, s)
    prev = np.asarray(s["a_prev"], dtype=np.int64)
    fixed = np.array([0 if r.then == KEEP else table.value_of_action(r.then) for r in table.rules], dtype=np.int64)
    keep = np.array([r.then == KEEP for r in table.rules])
    action = np.where(keep[idx], prev, fixed[idx])
    return action.astype(np.int64), idx


# ------------------------------------------------------------------------------------------------
# one state at a time, without numpy (the control loop's per-step decision)
# ------------------------------------------------------------------------------------------------
_PY_CMP = {"<": lambda x, y: x < y, "<=": lambda x, y: x <= y, ">": lambda x, y: x > y, ">=": lambda x, y: x >= y,
           "==": lambda x, y: x == y, "!=": lambda x, y: x != y}


def _compile(table: RuleTable, node: Any):
    kind = node[0]
    if kind == "in":
        vals = frozenset(table.value_of_action(x) for x in node[2])
        return lambda s: s["a_prev"] in vals
    if kind == "cmp":
        _, op, a, b = node
        prev_side = _is_prev(a) or _is_prev(b)
        fa, fb, f = _compile_operand(table, a, prev_side), _compile_operand(table, b, prev_side), _PY_CMP[op]
        return lambda s: f(fa(s), fb(s))
    if kind == "not":
        g = _compile(table, node[1])
        return lambda s: not g(s)
    ga, gb = _compile(table, node[1]), _compile(table, node[2])
    return (lambda s: ga(s) and gb(s)) if kind == "and" else (lambda s: ga(s) or gb(s))


def _compile_operand(table: RuleTable, node: Any, prev_side: bool):
    kind = node[0]
    if kind == "name":
        if node[1] == PREV:
            return lambda s: s["a_prev"]
        if prev_side and node[1] in {a.name for a in table.actions}:
            v = table.value_of_action(node[1])
            return lambda s: v
        key = node[1]
        return lambda s: s[key]
    if kind == "num":
        v = round(node[1]) if prev_side else node[1]
        return lambda s: v
    g = _compile_operand(table, node[1], prev_side)
    return lambda s: -g(s)


@per_table
def _one_state(table: RuleTable) -> tuple[list[Any], list[int | None], dict[int, Any]]:
    """The table compiled for one state: each rule's condition but the last's, each rule's action (None: keep), and
    each comparison of the conditions (keyed by the node's identity)."""
    conds = [_compile(table, r.when) for r in table.rules[:-1]]
    acts = [None if r.then == KEEP else table.value_of_action(r.then) for r in table.rules]
    nodes = {id(c): _compile(table, c) for r in table.rules if r.when is not None for c in comparisons(r.when)}
    return conds, acts, nodes


def holds_scalar(table: RuleTable, node: Any, state: dict[str, int]) -> bool:
    """Whether one comparison of the table's conditions (or any condition) holds for one state of Python ints, as
    `condition_holds` computes it (the teacher's traces ask this once per line written)."""
    f = _one_state(table)[2].get(id(node)) or _compile(table, node)
    return bool(f(state))


def label_scalar(table: RuleTable, state: dict[str, int]) -> tuple[int, int]:
    """(action value, rule index) of one state of Python ints, as `label` computes it."""
    conds, acts, _ = _one_state(table)
    i = next((j for j, f in enumerate(conds) if f(state)), len(conds))
    a = acts[i]
    return (int(state["a_prev"]) if a is None else a), i
