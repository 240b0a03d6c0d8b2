"""States of a rule table over its declared ranges: spec parameters in their ranges (constraints held), every
previous action, readings around every threshold a rule compares them with, inside each rule's region, and
anywhere in their declared range.

All values are integer counts of their shown decimals (engine.py); `label` gives each state its rule and action.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .engine import condition_holds, label, thresholds
from .expr import comparisons
from .schema import RuleTable

MAX_REJECTION_ROUNDS = 200


def _draw_box(q: Any, n: int, rng: np.random.Generator, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    a, b = (q.range[0] if lo is None else lo), (q.range[1] if hi is None else hi)
    return rng.integers(int(round(a * q.scale)), int(round(b * q.scale)) + 1, n)


def sample_params(table: RuleTable, n: int, rng: np.random.Generator,
                  ranges: dict[str, tuple[float, float]] | None = None) -> dict[str, np.ndarray]:
    """n spec parameter sets, uniform over the declared box (or `ranges`, per param) where every constraint holds."""
    ranges = ranges or {}
    for k in ranges:
        if k not in {p.name for p in table.params}:
            raise ValueError(f"params range {k!r}; allowed: {[p.name for p in table.params]}")
    out = {p.name: _draw_box(p, n, rng, *ranges.get(p.name, (None, None))) for p in table.params}
    for _ in range(MAX_REJECTION_ROUNDS):
        bad = ~constraints_hold(table, out)
        if not bad.any():
            return out
        k = int(bad.sum())
        for p in table.params:
            out[p.name][bad] = _draw_box(p, k, rng, *ranges.get(p.name, (None, None)))
    raise ValueError(f"rule table {table.name}: the constraints {[c for c, _ in table.constraints]} hold for almost "
                     f"no spec within the declared params ranges {ranges or ''}; widen a range or relax a constraint")


def constraints_hold(table: RuleTable, params: dict[str, np.ndarray]) -> np.ndarray:
    n = len(next(iter(params.values()))) if params else 0
    ok = np.ones(n, dtype=bool)
    for _, node in table.constraints:
        ok &= _param_condition(table, node, params)
    return ok


def _param_condition(table: RuleTable, node: Any, params: dict[str, np.ndarray]) -> np.ndarray:
    """A constraint over params, compared as exact rationals (params with different decimals compare right)."""
    from .engine import _rational

    kind = node[0]
    if kind == "cmp":
        _, op, a, b = node
        (na, da), (nb, db) = _rational(table, a, params), _rational(table, b, params)
        x, y = np.asarray(na, dtype=np.int64) * db, np.asarray(nb, dtype=np.int64) * da
        return {"<": x < y, "<=": x <= y, ">": x > y, ">=": x >= y, "==": x == y, "!=": x != y}[op]
    if kind == "not":
        return ~_param_condition(table, node[1], params)
    if kind == "in":
        raise ValueError("`in [...]` is for the previous action, not for constraints")
    a, b = _param_condition(table, node[1], params), _param_condition(table, node[2], params)
    return (a & b) if kind == "and" else (a | b)


def reading_pairs(table: RuleTable) -> dict[str, list[str]]:
    """Per reading, the thresholds and readings some rule compares it with."""
    out: dict[str, list[str]] = {q.name: [] for q in table.readings}
    for r in table.rules:
        if r.when is None:
            continue
        for c in comparisons(r.when):
            if c[0] != "cmp":
                continue
            a, b = c[2], c[3]
            if a[0] == "name" and b[0] == "name":
                for x, y in ((a[1], b[1]), (b[1], a[1])):
                    if x in out and y not in out[x]:
                        out[x].append(y)
    return out


def _readings(table: RuleTable, n: int, rng: np.random.Generator, s: dict[str, np.ndarray], near_fraction: float,
              far_fraction: float, reading_ranges: dict[str, tuple[float, float]], end_fraction: float = 0.0) -> None:
    """Fill each reading of s: near one of its thresholds, far (anywhere in range), at an end of its range
    (end_fraction: the end itself or within ten steps of it, where a reading can have one digit more), else
    around its thresholds."""
    pairs = reading_pairs(table)
    for q in table.readings:
        lo_d, hi_d = reading_ranges.get(q.name, q.range)
        lo, hi = int(round(lo_d * q.scale)), int(round(hi_d * q.scale))
        others = [o for o in pairs[q.name] if o in s]
        if others:
            stack = np.stack([s[o] for o in others])
            t_lo, t_hi = stack.min(0), stack.max(0)
            widen = np.maximum(t_hi - t_lo, int(0.1 * (hi - lo)))
            e_lo, e_hi = np.maximum(t_lo - widen, lo), np.minimum(t_hi + widen, hi)
            empty = e_lo > e_hi  # a narrowed reading range that misses the thresholds: uniform over it
            e_lo, e_hi = np.where(empty, lo, e_lo), np.where(empty, hi, e_hi)
            v = rng.integers(e_lo, e_hi + 1)
            near = rng.random(n) < near_fraction
            k = int(near.sum())
            which = stack[rng.integers(0, len(others), k), np.flatnonzero(near)]
            on = rng.random(k) < 0.35
            d = rng.choice([-1, 1], k) * np.where(rng.random(k) < 0.5, 1, rng.integers(2, 11, k))
            v[near] = which + np.where(on, 0, d)
        else:
            v = rng.integers(lo, hi + 1, n)
        far = (rng.random(n) < far_fraction) | (v < lo) | (v > hi)  # outside the range: anywhere in it instead
        v[far] = rng.integers(lo, hi + 1, int(far.sum()))
        if end_fraction:
            end = rng.random(n) < end_fraction
            k = int(end.sum())
            step = np.where(rng.random(k) < 0.5, 0, rng.integers(1, 11, k))
            v[end] = np.where(rng.random(k) < 0.5, lo + step, hi - step).clip(lo, hi)
        s[q.name] = v


def sample_states(table: RuleTable, n: int, rng: np.random.Generator,
                  params: dict[str, tuple[float, float]] | None = None,
                  readings: dict[str, tuple[float, float]] | None = None, near_fraction: float = 0.35,
                  rule_fraction: float = 0.4, far_fraction: float = 0.05,
                  end_fraction: float = 0.0) -> dict[str, np.ndarray]:
    """n labelled states: params over their ranges (narrowed by `params`), a_prev uniform over the actions, readings
    (within `readings` where given, else their declared ranges) near a threshold (near_fraction), anywhere in range
    (far_fraction), at either end of the range (end_fraction) or around the thresholds; rule_fraction of the rows
    are redrawn until a rule drawn uniformly fires, so rare rules (latches, defaults) are covered. Keys: params,
    readings, thresholds, a_prev, expert_action, rule (index into table.rules)."""
    readings = readings or {}
    for k in readings:
        if k not in {q.name for q in table.readings}:
            raise ValueError(f"readings range {k!r}; allowed: {[q.name for q in table.readings]}")
    s: dict[str, np.ndarray] = sample_params(table, n, rng, params)
    s.update(thresholds(table, s))
    s["a_prev"] = np.asarray(table.action_values, dtype=np.int64)[rng.integers(0, len(table.actions), n)]
    _readings(table, n, rng, s, near_fraction, far_fraction, readings, end_fraction)
    placed = np.flatnonzero(rng.random(n) < rule_fraction)
    want = rng.integers(0, len(table.rules), len(placed))
    for _ in range(MAX_REJECTION_ROUNDS):
        if not len(placed):
            break
        _, idx = label(table, {k: v[placed] for k, v in s.items()})
        todo = idx != want
        placed, want = placed[todo], want[todo]
        if not len(placed):
            break
        fresh = {k: v[placed].copy() for k, v in s.items()}
        fresh.update(sample_params(table, len(placed), rng, params))
        fresh.update(thresholds(table, fresh))
        fresh["a_prev"] = np.asarray(table.action_values)[rng.integers(0, len(table.actions), len(placed))]
        _readings(table, len(placed), rng, fresh, near_fraction, far_fraction, readings, end_fraction)
        for k, v in fresh.items():
            s[k][placed] = v
    s["expert_action"], s["rule"] = label(table, s)
    return s


def on_threshold(table: RuleTable, s: dict[str, np.ndarray]) -> np.ndarray:
    """Whether a reading equals a threshold some rule compares it with."""
    out = np.zeros(len(s["a_prev"]), dtype=bool)
    for q, others in reading_pairs(table).items():
        for o in others:
            out |= s[q] == s[o]
    return out


def fires(table: RuleTable, s: dict[str, np.ndarray]) -> np.ndarray:
    """(rules, states) booleans: whether each rule's condition holds (whatever the earlier rules say)."""
    n = len(s["a_prev"])
    return np.stack([np.broadcast_to(condition_holds(table, r.when, s), n) if r.when is not None
                     else np.ones(n, dtype=bool) for r in table.rules])
