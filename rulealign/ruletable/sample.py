"""States of a rule table over its declared ranges: spec parameters in their ranges (constraints held), every
previous action, readings around every threshold a rule compares them with, inside each rule's region, and
anywhere in their declared range.

All values are integer counts of their shown decimals (engine.py); `label` gives each state its rule and action.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .cache import per_table
from .engine import PREV, condition_holds, label, thresholds
from .expr import comparisons
from .schema import RuleTable

MAX_REJECTION_ROUNDS = 200


def _int_digits(v: np.ndarray, scale: int) -> np.ndarray:
    """Integer digits of each |value| shown (0.4 -> 1, 17.4 -> 2, 109.7 -> 3) of integer counts at `scale`."""
    a = np.abs(np.asarray(v, dtype=np.int64)) // scale
    return np.where(a == 0, 1, np.floor(np.log10(np.maximum(a, 1))).astype(np.int64) + 1)


def _magnitude_bounds(k: np.ndarray, sign: np.ndarray, scale: int, lo: Any, hi: Any) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (counts at `scale`) of the values of that sign with k integer digits, within [lo, hi]."""
    k = np.maximum(k, 1)
    m_lo = np.where(k == 1, 0, 10 ** (k - 1) * scale)
    m_hi = 10 ** k * scale - 1
    return (np.maximum(np.where(sign > 0, m_lo, -m_hi), lo), np.minimum(np.where(sign > 0, m_hi, -m_lo), hi))


def digit_shifted(t: np.ndarray, lo: Any, hi: Any, scale: int, rng: np.random.Generator) -> np.ndarray:
    """A value of the sign of each t with one integer digit fewer or more (uniform among those, within [lo, hi]):
    T 11.0 or 14.1 against a limit of 109.7, T 174.0 against 17.4. Comparing them takes the digit pairs' alignment
    (leading zeros included), which a tiny model trained on like-sized numbers miscopies. t where neither exists."""
    t = np.asarray(t, dtype=np.int64)
    n = len(t)
    k = _int_digits(t, scale)
    sign = np.where(t < 0, -1, 1)
    lo_up, hi_up = _magnitude_bounds(k + 1, sign, scale, lo, hi)
    lo_dn, hi_dn = _magnitude_bounds(k - 1, sign, scale, lo, hi)
    # each way in proportion to its values, up to a tenth of the range (0..100: 100.0 alone stays rare)
    tenth = 0.1 * (np.asarray(hi) - np.asarray(lo) + 1)
    w_up = np.minimum(1.0, np.maximum(hi_up - lo_up + 1, 0) / tenth)
    w_dn = np.where(k > 1, np.minimum(1.0, np.maximum(hi_dn - lo_dn + 1, 0) / tenth), 0.0)
    up = rng.random(n) * np.maximum(w_up + w_dn, 1e-12) < w_up
    a, b = np.where(up, lo_up, lo_dn), np.where(up, hi_up, hi_dn)
    v = a + np.floor(rng.random(n) * np.maximum(b - a + 1, 1)).astype(np.int64)
    return np.where(w_up + w_dn > 0, v, t)


def digit_boundaries(lo: int, hi: int, scale: int) -> list[int]:
    """The values inside (lo, hi) (counts at `scale`) where the count of integer digits changes, of either sign:
    0..100 -> [10.0] (the range's ends are end_fraction's). Shown, 10.0 and 100.0 share their leading digits, and a
    tiny model that meets the end 100.0 far more often than 10.0 reads 10.0 as 100.0."""
    out, k = [], 1
    while 10 ** k * scale <= max(abs(lo), abs(hi)):
        out += [b for b in (-(10 ** k) * scale, 10 ** k * scale) if lo < b < hi]
        k += 1
    return sorted(out)


def digit_strata(lo: int, hi: int, scale: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """n values in [lo, hi] (counts at `scale`) whose count of integer digits is uniform over the counts the range
    holds, each uniform within its count (either sign): -30..120 gives 1, 2 and 3 digits a third each, where a
    uniform draw gives 3 digits 13 %. A count holding under a tenth of the range is drawn in proportion."""
    top = int(_int_digits(np.array([max(abs(lo), abs(hi))]), scale)[0])
    spans = []
    for k in range(1, top + 1):
        parts = []
        for sign in (1, -1):
            a, b = (int(x[0]) for x in _magnitude_bounds(np.array([k]), np.array([sign]), scale, lo, hi))
            b = min(b, -1) if sign < 0 else b  # zero counts once, with the positive values
            if a <= b:
                parts.append((a, b))
        if parts:
            spans.append(parts)
    # a count whose values are under a tenth of the range is drawn in proportion (0..100: 100.0 stays rare)
    width = np.array([sum(b - a + 1 for a, b in parts) for parts in spans], dtype=np.float64)
    weight = np.minimum(1.0, width / (0.1 * (hi - lo + 1)))
    pick = rng.choice(len(spans), n, p=weight / weight.sum())
    out = np.empty(n, dtype=np.int64)
    for i, parts in enumerate(spans):
        rows = np.flatnonzero(pick == i)
        widths = np.array([b - a + 1 for a, b in parts], dtype=np.float64)
        u = np.floor(rng.random(len(rows)) * widths.sum()).astype(np.int64)
        edges = np.cumsum(widths).astype(np.int64)
        j = np.searchsorted(edges, u, side="right")
        starts = np.array([a for a, _ in parts]) - np.concatenate([[0], edges[:-1]])
        out[rows] = u + starts[j]
    return out


def _draw_box(q: Any, n: int, rng: np.random.Generator, lo: float | None = None, hi: float | None = None,
              strata: bool = False) -> np.ndarray:
    a, b = (q.range[0] if lo is None else lo), (q.range[1] if hi is None else hi)
    a, b = int(round(a * q.scale)), int(round(b * q.scale))
    return digit_strata(a, b, q.scale, n, rng) if strata else rng.integers(a, b + 1, n)


END_SHARE = 0.15  # a range's "end": its lowest or highest 15 % (the held-out families' `<name>_low`/`_high`)


def range_end(lo: float, hi: float, which: str) -> tuple[float, float]:
    """The lowest ("low") or highest ("high") END_SHARE of [lo, hi]."""
    w = (hi - lo) * END_SHARE
    return (lo, lo + w) if which == "low" else (hi - w, hi)


def _draw_end_regions(q: Any, k: int, rng: np.random.Generator, lo: float, hi: float) -> np.ndarray:
    """k values of q, each in the lowest or the highest END_SHARE of [lo, hi] (half and half)."""
    low = rng.random(k) < 0.5
    return np.where(low, _draw_box(q, k, rng, *range_end(lo, hi, "low")),
                    _draw_box(q, k, rng, *range_end(lo, hi, "high")))


def sample_params(table: RuleTable, n: int, rng: np.random.Generator,
                  ranges: dict[str, tuple[float, float]] | None = None, strata: bool = False,
                  end_fraction: float = 0.0) -> dict[str, np.ndarray]:
    """n spec parameter sets, uniform over the declared box (or `ranges`, per param) where every constraint holds
    (strata: each param's count of integer digits uniform, `digit_strata`; end_fraction: each param, independently,
    in the lowest or highest END_SHARE of its range, so specs with several params at their ends are trained)."""
    ranges = ranges or {}
    for k in ranges:
        if k not in {p.name for p in table.params}:
            raise ValueError(f"params range {k!r}; allowed: {[p.name for p in table.params]}")

    def draw(p: Any, k: int) -> np.ndarray:
        v = _draw_box(p, k, rng, *ranges.get(p.name, (None, None)), strata=strata)
        if end_fraction and p.name not in ranges:
            end = np.flatnonzero(rng.random(k) < end_fraction)
            v[end] = _draw_end_regions(p, len(end), rng, *p.range)
        return v

    out = {p.name: draw(p, n) for p in table.params}
    for _ in range(MAX_REJECTION_ROUNDS):
        bad = ~constraints_hold(table, out)
        if not bad.any():
            return out
        k = int(bad.sum())
        for p in table.params:
            out[p.name][bad] = draw(p, k)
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


@per_table
def prev_gates(table: RuleTable) -> dict[str, dict[str, list[int]]]:
    """Per reading and what it is compared with, the previous actions under which a rule reads that comparison:
    `prev == alarm and L >= L_reset` reads L against L_reset only after ALARM (its line short-circuits on `prev`
    otherwise). Only rules whose condition is a conjunction (`and` alone) are read this way."""
    from .engine import _side

    out: dict[str, dict[str, list[int]]] = {q.name: {} for q in table.readings}

    def leaves(node: Any) -> list[Any] | None:
        if node[0] in ("cmp", "in"):
            return [node]
        if node[0] == "and":
            a, b = leaves(node[1]), leaves(node[2])
            return None if a is None or b is None else a + b
        return None

    for r in table.rules:
        got = leaves(r.when) if r.when is not None else None
        if not got:
            continue
        vals: list[int] = []
        pairs = []
        for c in got:
            if c[0] == "in":
                vals += [table.value_of_action(x) for x in c[2]]
            elif c[1] == "==" and ("name", PREV) in (c[2], c[3]):
                other = c[3] if c[2] == ("name", PREV) else c[2]
                vals.append(int(_side(table, other, {}, True)))
            elif c[2][0] == "name" and c[3][0] == "name" and ("name", PREV) not in (c[2], c[3]):
                pairs.append((c[2][1], c[3][1]))
        for a, b in pairs:
            for x, y in ((a, b), (b, a)):
                if x in out and vals:
                    out[x].setdefault(y, [])
                    out[x][y] += [v for v in vals if v not in out[x][y]]
    return out


@dataclass(frozen=True)
class ReadingDraws:
    """How the readings of sampled states are drawn (each a chance per reading; `_readings` documents each draw)."""
    near_fraction: float = 0.35
    far_fraction: float = 0.05
    end_fraction: float = 0.0
    shift_fraction: float = 0.0
    prev_gate_fraction: float = 0.0
    reading_end_fraction: float = 0.0
    digit_boundary_fraction: float = 0.0


def _readings(table: RuleTable, n: int, rng: np.random.Generator, s: dict[str, np.ndarray],
              reading_ranges: dict[str, tuple[float, float]], draws: ReadingDraws) -> None:
    """Fill each reading of s: near one of its thresholds, far (anywhere in range), at an end of its range
    (end_fraction: the end itself or within ten steps of it, where a reading can have one digit more), anywhere in
    the lowest or highest END_SHARE of its range (reading_end_fraction: the held-out `<reading>_low_end`/`_high_end`
    families' regions), on or near a value where its count of integer digits changes (digit_boundary_fraction,
    `digit_boundaries`), one integer digit fewer or more than one of its thresholds (shift_fraction,
    `digit_shifted`), else around its thresholds."""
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
            near = rng.random(n) < draws.near_fraction
            k = int(near.sum())
            pick = rng.integers(0, len(others), k)
            which = stack[pick, np.flatnonzero(near)]
            on = rng.random(k) < 0.35
            d = rng.choice([-1, 1], k) * np.where(rng.random(k) < 0.5, 1, rng.integers(2, 11, k))
            v[near] = which + np.where(on, 0, d)
            # prev_gate_fraction of the states near a comparison some rule reads only after given previous actions
            # get one of them (near L_reset the alarm's latch is read only after ALARM: a uniform a_prev reads it a
            # fifth as often)
            gates = prev_gates(table)[q.name] if draws.prev_gate_fraction else {}
            rows = np.flatnonzero(near)
            for j, o in enumerate(others):
                if gates.get(o):
                    sel = rows[(pick == j) & (rng.random(k) < draws.prev_gate_fraction)]
                    s["a_prev"][sel] = rng.choice(np.asarray(gates[o], dtype=np.int64), len(sel))
        else:
            v = rng.integers(lo, hi + 1, n)
        far = (rng.random(n) < draws.far_fraction) | (v < lo) | (v > hi)  # outside the range: anywhere in it instead
        v[far] = rng.integers(lo, hi + 1, int(far.sum()))
        if draws.end_fraction:
            end = rng.random(n) < draws.end_fraction
            k = int(end.sum())
            step = np.where(rng.random(k) < 0.5, 0, rng.integers(1, 11, k))
            v[end] = np.where(rng.random(k) < 0.5, lo + step, hi - step).clip(lo, hi)
        if draws.reading_end_fraction:
            # H 10-15 % of 0-100 sits in its low end, rarely near a threshold: an end-region draw trains it
            # beside the 100.0 the end draw gives, which shares its leading digits
            reg = np.flatnonzero(rng.random(n) < draws.reading_end_fraction)
            v[reg] = _draw_end_regions(q, len(reg), rng, lo_d, hi_d)
        bounds = digit_boundaries(lo, hi, q.scale) if draws.digit_boundary_fraction else []
        if bounds:
            at = np.flatnonzero(rng.random(n) < draws.digit_boundary_fraction)
            step = np.where(rng.random(len(at)) < 0.5, 0, rng.integers(-10, 11, len(at)))
            v[at] = (np.asarray(bounds)[rng.integers(0, len(bounds), len(at))] + step).clip(lo, hi)
        if draws.shift_fraction and others:
            sh = np.flatnonzero(rng.random(n) < draws.shift_fraction)
            which = stack[rng.integers(0, len(others), len(sh)), sh]
            v[sh] = digit_shifted(which, lo, hi, q.scale, rng)
        s[q.name] = v


def sample_states(table: RuleTable, n: int, rng: np.random.Generator,
                  params: dict[str, tuple[float, float]] | None = None,
                  readings: dict[str, tuple[float, float]] | None = None, near_fraction: float = 0.35,
                  rule_fraction: float = 0.4, far_fraction: float = 0.05,
                  end_fraction: float = 0.0, shift_fraction: float = 0.0,
                  digit_strata: bool = False, param_end_fraction: float = 0.0,
                  prev_gate_fraction: float = 0.0, reading_end_fraction: float = 0.0,
                  digit_boundary_fraction: float = 0.0) -> dict[str, np.ndarray]:
    """n labelled states: params over their ranges (narrowed by `params`), a_prev uniform over the actions, readings
    (within `readings` where given, else their declared ranges) near a threshold (near_fraction), anywhere in range
    (far_fraction), at either end of the range (end_fraction), anywhere in its lowest or highest 15 %
    (reading_end_fraction), on or near 10.0, 100.0, ... (digit_boundary_fraction), one integer digit off a threshold
    (shift_fraction)
    or around the thresholds (digit_strata, param_end_fraction: the params' draw, `sample_params`; prev_gate_fraction:
    of the states near a comparison a rule reads only after given previous actions, the share that carry one,
    `prev_gates`); rule_fraction of the rows
    are redrawn until a rule drawn uniformly fires, so rare rules (latches, defaults) are covered. Keys: params,
    readings, thresholds, a_prev, expert_action, rule (index into table.rules)."""
    readings = readings or {}
    for k in readings:
        if k not in {q.name for q in table.readings}:
            raise ValueError(f"readings range {k!r}; allowed: {[q.name for q in table.readings]}")
    s: dict[str, np.ndarray] = sample_params(table, n, rng, params, digit_strata, param_end_fraction)
    s.update(thresholds(table, s))
    s["a_prev"] = np.asarray(table.action_values, dtype=np.int64)[rng.integers(0, len(table.actions), n)]
    draws = ReadingDraws(near_fraction, far_fraction, end_fraction, shift_fraction, prev_gate_fraction,
                         reading_end_fraction, digit_boundary_fraction)
    _readings(table, n, rng, s, readings, draws)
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
        fresh.update(sample_params(table, len(placed), rng, params, digit_strata, param_end_fraction))
        fresh.update(thresholds(table, fresh))
        fresh["a_prev"] = np.asarray(table.action_values)[rng.integers(0, len(table.actions), len(placed))]
        _readings(table, len(placed), rng, fresh, readings, draws)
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
