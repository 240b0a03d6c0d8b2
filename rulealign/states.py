"""The state: its keys, how states are sampled and labelled, and how they become dataset columns and rows.

A state is what the action agent is shown (T, the four thresholds, a_prev, the unit symbol), held in
integer tenths of the values as shown (docs/method.md §2); datasets store them as one-decimal floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .plants.base import rollout_hrbc
from .plants.thermal import PlantParams
from .rules import RULES, TABLE, expert_action_tenths
from .scenarios import rng_for, sample_scenarios
from .spec import THRESHOLD_KEYS, thresholds_tenths, to_tenths
from .text import render_prompts

# What the agent is shown (the prompt's fields)
PROMPT_KEYS = ("T", *THRESHOLD_KEYS, "a_prev", "unit")
# A state as records and failure sets carry it (the ambient too: the digital twin needs it)
STATE_KEYS = ("T", *THRESHOLD_KEYS, "T_out", "a_prev", "unit")
# Temperature columns of a states dataset (one-decimal floats)
TEMPERATURE_KEYS = ("T", "T_set", *THRESHOLD_KEYS, "T_out")
SOURCES = ("trajectory", "threshold", "rebalance", "spec_range")


def state_of(row: dict[str, Any]) -> dict[str, int]:
    """Integer-tenths view of a state row (dataset row or JSON record)."""
    out = {k: int(to_tenths(row[k])) for k in ("T", *THRESHOLD_KEYS)}
    out["a_prev"] = int(row["a_prev"])
    return out


def expert_of(s: dict[str, int]) -> tuple[int, str]:
    """(expert action, rule id) of an integer-tenths state (`state_of`)."""
    a, idx = expert_action_tenths(s["T"], s["T_low"], s["T_high"], s["T_safe_low"], s["T_safe_high"], s["a_prev"])
    return int(a), RULES[int(idx)]


def expert_of_row(row: dict[str, Any]) -> tuple[int, str]:
    return expert_of(state_of(row))


def rows_from_columns(cols: dict[str, Any], keys: Sequence[str] = STATE_KEYS, n: int | None = None,
                      ) -> list[dict[str, Any]]:
    """Row dicts from dataset columns (a_prev and labels as Python ints)."""
    n = len(cols[keys[0]]) if n is None else n
    ints = {"a_prev", "expert_action"}
    return [{k: (int(cols[k][i]) if k in ints else cols[k][i]) for k in keys} for i in range(n)]


def sample_states(
    n: int,
    seed: int,
    stream: str = "train",
    threshold_fraction: float = 0.4,
    on_threshold_share: float = 0.35,
    perturb_prev: float = 0.3,
    band: float = 2.0,
    safety_margin: float = 5.0,
    episode_steps: int = 500,
    plant: PlantParams | None = None,
    kinds: tuple[str, ...] = ("paper", "feasible"),
    min_rule_share: float = 0.06,
) -> dict[str, np.ndarray]:
    """Labelled states as numpy arrays (temperatures in integer tenths, as shown). No prompts."""
    rng = rng_for(seed, stream)
    n_thr = int(round(n * threshold_fraction))
    # Trajectory pool: enough episodes that every row can be drawn without replacement.
    per_kind = max(16, math.ceil(n / (episode_steps * len(kinds))))
    pools = []
    for k, kind in enumerate(kinds):
        scn = sample_scenarios(per_kind, episode_steps, seed=int(rng.integers(2**31)), stream=stream, kind=kind)
        r = rollout_hrbc(scn, band, safety_margin, plant)
        B, S = r.T.shape
        pools.append(
            {
                "T": to_tenths(r.T).ravel(),
                "T_out": to_tenths(r.T_out).ravel(),
                "a_prev": r.a_prev.ravel(),
                "T_set": np.repeat(to_tenths(scn.T_set), S),
                "kind": np.full(B * S, k, dtype=np.int64),
            }
        )
    pool = {key: np.concatenate([p[key] for p in pools]) for key in pools[0]}
    pick = rng.choice(len(pool["T"]), size=n, replace=len(pool["T"]) < n)
    rows = {k: v[pick].copy() for k, v in pool.items()}

    th = thresholds_tenths(rows["T_set"] / 10, band, safety_margin)

    source = np.zeros(n, dtype=np.int64)  # 0 trajectory, 1 threshold
    redraw = rng.random(n) < perturb_prev
    thr_rows = rng.permutation(n)[:n_thr]
    source[thr_rows] = 1
    redraw[thr_rows] = True
    rows["a_prev"][redraw] = rng.integers(-2, 3, int(redraw.sum()))

    thr_val = _one_threshold(th, thr_rows, rng)
    on = rng.random(n_thr) < on_threshold_share
    near = rng.choice([-1, 1], n_thr) * np.where(rng.random(n_thr) < 0.5, 1, rng.integers(2, 11, n_thr))
    rows["T"][thr_rows] = thr_val + np.where(on, 0, near)

    action, rule = expert_action_tenths(rows["T"], th["T_low"], th["T_high"], th["T_safe_low"],
                                        th["T_safe_high"], rows["a_prev"])
    # Rebalance: trajectory rows of over-represented rules are re-placed so every rule reaches
    # min_rule_share (closed-loop HRBC rarely visits `default`: it latches).
    counts = np.bincount(rule, minlength=len(RULES))
    target = int(math.ceil(min_rule_share * n))
    for r_idx in np.flatnonzero(counts < target):
        donors_rules = np.flatnonzero(counts > 2 * target)
        donors = np.flatnonzero((source == 0) & np.isin(rule, donors_rules))
        take = rng.permutation(donors)[: target - counts[r_idx]]
        T_new, prev_new = _place_for_rule(RULES[r_idx], {k: v[take] for k, v in th.items()}, rng)
        rows["T"][take], rows["a_prev"][take] = T_new, prev_new
        source[take] = 2
        action, rule = expert_action_tenths(rows["T"], th["T_low"], th["T_high"], th["T_safe_low"],
                                            th["T_safe_high"], rows["a_prev"])
        counts = np.bincount(rule, minlength=len(RULES))
    on_threshold = np.zeros(n, dtype=bool)
    for name in THRESHOLD_KEYS:
        on_threshold |= rows["T"] == th[name]
    return {**rows, **th, "expert_action": action, "rule": rule, "source": source, "on_threshold": on_threshold}


def _one_threshold(th: dict[str, np.ndarray], rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """At each of `rows` (indices), one of the four thresholds drawn uniformly."""
    which = rng.integers(0, 4, len(rows))
    return np.stack([th[name][rows] for name in THRESHOLD_KEYS])[which, np.arange(len(rows))]


def _place_for_rule(rule: str, th: dict[str, np.ndarray], rng: np.random.Generator):
    """Temperatures (tenths) and a_prev that make `rule` fire, spread over its whole region, from the table's rules:
    a rule `T >= X` (or `T <= X`) with no earlier rule on its side puts T up to 10 degC past X; a rule `T > X` (or
    `T < X`) puts T between X and the threshold of the earlier rule on its side; a closing rule over the previous
    action puts T inside the innermost thresholds and draws a previous action that makes it fire."""
    from .ruletable.engine import condition_holds
    from .ruletable.text import prev_tail

    k = len(next(iter(th.values())))
    i = RULES.index(rule)
    values = sorted(TABLE.action_values, key=lambda v: (abs(v), v))
    prev = np.asarray(sorted(values))[rng.integers(0, len(values), k)]
    reading = TABLE.readings[0].name
    sides = [(r.when[1], r.when[3][1]) for r in TABLE.rules[:prev_tail(TABLE)]]  # (op, threshold) in order
    if i < len(sides):
        op, x = sides[i]
        up = op in (">", ">=")
        earlier = [t for o, t in sides[:i] if (o in (">", ">=")) == up]
        if not earlier:
            d = rng.integers(0, 101, k)
            return (th[x] + d if up else th[x] - d), prev
        y = th[earlier[-1]]
        if up:
            return rng.integers(th[x] + 1, np.maximum(y, th[x] + 2)), prev  # y = x + 0.1: no state of this rule
        return rng.integers(np.minimum(y + 1, th[x] - 1), th[x]), prev
    inner_hi = th[[t for o, t in sides if o in (">", ">=")][-1]]
    inner_lo = th[[t for o, t in sides if o in ("<", "<=")][-1]]
    T = rng.integers(inner_lo, inner_hi + 1)
    r = TABLE.rules[i]
    fits = [v for v in values
            if r.when is None or bool(condition_holds(TABLE, r.when, {reading: 0, "a_prev": np.int64(v)}))]
    if r.when is None:  # the default: a previous action no closing rule before it takes
        fits = [v for v in values if not any(bool(condition_holds(TABLE, q.when, {reading: 0, "a_prev": np.int64(v)}))
                                             for q in TABLE.rules[prev_tail(TABLE):-1])]
    if len(fits) == 1:
        return T, np.full(k, fits[0], dtype=np.int64)
    return T, np.asarray(fits)[rng.integers(0, len(fits), k)]


def states_to_columns(arr: dict[str, np.ndarray], units: list[str], style: str, seed: int,
                      unit_col: list[str] | None = None) -> dict[str, Any]:
    """Dataset columns: temperatures as one-decimal floats (exactly tenths/10), rule ids, chat prompts.
    Each row's unit is drawn from `units`, unless `unit_col` gives one per row."""
    n = len(arr["T"])
    if unit_col is None:
        rng = np.random.default_rng(seed)
        unit_col = [units[i] for i in rng.integers(0, len(units), n)] if len(units) > 1 else [units[0]] * n
    prompts = render_prompts(arr["T"], arr["T_low"], arr["T_high"], arr["T_safe_low"], arr["T_safe_high"],
                             arr["a_prev"], unit_col, style)
    cols: dict[str, Any] = {
        k: (arr[k] / 10.0) for k in ("T", "T_set", "T_low", "T_high", "T_safe_low", "T_safe_high", "T_out")
    }
    cols.update(
        a_prev=arr["a_prev"].astype(np.int64),
        expert_action=arr["expert_action"].astype(np.int64),
        rule=np.asarray(RULES, dtype=object)[arr["rule"]].tolist(),
        unit=unit_col,
        source=np.asarray(SOURCES, dtype=object)[arr["source"]].tolist(),
        on_threshold=arr["on_threshold"],
        prompt=prompts,
    )
    return cols


def rule_shares(rule_idx: np.ndarray) -> dict[str, float]:
    c = np.bincount(np.asarray(rule_idx), minlength=len(RULES)) / max(len(rule_idx), 1)
    return {r: float(c[i]) for i, r in enumerate(RULES)}




# --------------------------------------------------------------------------------------------
# States over the supported spec range, unit symbols, and the generalization families
# --------------------------------------------------------------------------------------------
LETTERS = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"
NEVER_IN_POOL = "F"  # protocol (iii)'s symbol: no unit the training data draws from contains it


def sample_spec_states(n: int, rng: np.random.Generator, spec_range: Any = None,
                       T_set: tuple[float, float] | None = None, band: tuple[float, float] | None = None,
                       margin: tuple[float, float] | None = None, near_fraction: float = 0.35,
                       rule_fraction: float = 0.4, far_fraction: float = 0.05,
                       T_range: tuple[float, float] | None = None,
                       past_limits: float | None = None, shift_fraction: float = 0.0,
                       digit_strata: bool = False) -> dict[str, np.ndarray]:
    """Labelled states with a spec drawn per row (integer tenths), by default over the whole supported range.

    `T_set`, `band` and `margin` narrow the draw (margin is clipped to (band, margin_max]). Temperatures:
    near_fraction on or within 1.0 degC of one of the four thresholds, rule_fraction inside one rule's
    region (rules drawn uniformly, so latch and default are covered), far_fraction anywhere in the
    range's T, the rest uniform over the safety envelope widened by 30 degC; a_prev uniform in -2..2.
    `T_range` instead draws every temperature uniformly in that range; `past_limits` (degC) every temperature
    uniformly from that far past a safety limit to the end of the range's T, on either side. `digit_strata` draws
    T_set with its count of integer digits uniform (rulealign.ruletable.sample.digit_strata: setpoints of 100-120
    degC a third of the rows, not 13 %); shift_fraction of the rows get a T with one integer digit fewer or more
    than one of the thresholds (`digit_shifted`: T 14.1 against 109.7)."""
    from .ruletable.sample import digit_shifted
    from .ruletable.sample import digit_strata as strata
    from .spec import SUPPORTED_RANGE

    R = spec_range or SUPPORTED_RANGE
    s_lo, s_hi = (int(x) for x in to_tenths(T_set or R.T_set))
    b_lo, b_hi = (int(x) for x in to_tenths(band or R.band))
    m_hi = int(to_tenths(R.margin_max))
    T_lo, T_hi = (int(x) for x in to_tenths(R.T))
    s = strata(s_lo, s_hi, 10, n, rng) if digit_strata else rng.integers(s_lo, s_hi + 1, n)
    b = rng.integers(b_lo, b_hi + 1, n)
    if margin is None:
        m = b + 1 + (rng.random(n) * (m_hi - b)).astype(np.int64)
    else:
        mm_lo, mm_hi = (int(x) for x in to_tenths(margin))
        m = np.clip(rng.integers(mm_lo, mm_hi + 1, n), b + 1, m_hi)
    th = {"T_low": s - b, "T_high": s + b, "T_safe_low": s - m, "T_safe_high": s + m}
    prev = rng.integers(-2, 3, n)
    kind = rng.random(n)
    T = rng.integers(th["T_safe_low"] - 300, th["T_safe_high"] + 301)
    far = rng.random(n) < far_fraction
    T[far] = rng.integers(T_lo, T_hi + 1, int(far.sum()))
    near = kind < near_fraction
    k = int(near.sum())
    thr_val = _one_threshold(th, np.flatnonzero(near), rng)
    on = rng.random(k) < 0.35
    d = rng.choice([-1, 1], k) * np.where(rng.random(k) < 0.5, 1, rng.integers(2, 11, k))
    T[near] = thr_val + np.where(on, 0, d)
    placed = np.flatnonzero((kind >= near_fraction) & (kind < near_fraction + rule_fraction))
    r_pick = rng.integers(0, len(RULES), len(placed))
    for r_idx in range(len(RULES)):
        take = placed[r_pick == r_idx]
        if len(take):
            T[take], prev[take] = _place_for_rule(RULES[r_idx], {kk: v[take] for kk, v in th.items()}, rng)
    if shift_fraction:
        sh = np.flatnonzero(rng.random(n) < shift_fraction)
        T[sh] = digit_shifted(_one_threshold(th, sh, rng), T_lo, T_hi, 10, rng)
    T = np.clip(T, T_lo, T_hi)
    if T_range is not None:
        lo_t, hi_t = (int(x) for x in to_tenths(T_range))
        T = rng.integers(lo_t, hi_t + 1, n)
    elif past_limits is not None:
        d = int(to_tenths(past_limits))
        up = rng.random(n) < 0.5
        T = np.where(up, rng.integers(th["T_safe_high"] + d, T_hi + 1), rng.integers(T_lo, th["T_safe_low"] - d + 1))
    action, rule = expert_action_tenths(T, th["T_low"], th["T_high"], th["T_safe_low"], th["T_safe_high"], prev)
    on_threshold = np.zeros(n, dtype=bool)
    for name in THRESHOLD_KEYS:
        on_threshold |= T == th[name]
    return {"T": T, "T_set": s, "T_out": T.copy(), "a_prev": prev, "kind": np.full(n, -1), **th,
            "expert_action": action, "rule": rule, "source": np.full(n, SOURCES.index("spec_range")),
            "on_threshold": on_threshold}


UNIT_POOL_SIZE = 1000


def unit_pool(n: int = UNIT_POOL_SIZE, seed: int = 0, exclude: str = NEVER_IN_POOL,
              three_share: float = 0.6, repeat_share: float = 0.3) -> list[str]:
    """The unit symbols training data draws from (a fixed list for a seed): every single letter but the excluded
    ones, then 2- and 3-letter symbols that contain none of them. Of the multi-letter symbols, `three_share` have
    three letters and `repeat_share` repeat a letter (`mm`, `kWk`, `ddj`): a copy that only follows "the letter
    after the one just written" fails on those, so the pool makes the model track positions too."""
    letters = [c for c in LETTERS if c not in exclude]
    rng = np.random.default_rng([seed, 4242])
    pool, seen = list(letters), set(letters)
    while len(pool) < n:
        k = 3 if rng.random() < three_share else 2
        u = list(rng.choice(letters, k))
        if rng.random() < repeat_share:
            i, j = rng.choice(k, 2, replace=False)
            u[j] = u[i]
        u = "".join(u)
        if u not in seen:
            pool.append(u)
            seen.add(u)
    return pool


def unseen_units(n: int, rng: np.random.Generator, pool: Sequence[str]) -> list[str]:
    """n unit symbols of 1-3 ASCII letters that are not in the pool (F and symbols containing it included)."""
    pool_set, out = set(pool), []
    while len(out) < n:
        u = "".join(rng.choice(list(LETTERS), int(rng.integers(1, 4))))
        if u not in pool_set:
            out.append(u)
    return out


# family -> (description, sampler keyword arguments, unit: "Q" | "F" | "unseen")
FAMILIES: dict[str, tuple[str, dict[str, Any], str]] = {
    "like_training": ("the paper's grid: HRBC trajectories (paper, feasible, hard), T_set 0-40, band 2, margin 5, "
                      "unit Q", {"grid": True}, "Q"),
    "hot_setpoints": ("T_set 40-120 degC (lab heaters, ovens), band and margin over the supported range",
                      {"T_set": (40.0, 120.0)}, "Q"),
    "negative_setpoints": ("T_set -30-0 degC (cold storage), band and margin over the supported range",
                           {"T_set": (-30.0, 0.0)}, "Q"),
    "narrow_bands": ("band 0.5-1.0, margin up to band + 3, T_set over the supported range",
                     {"band": (0.5, 1.0), "margin": (0.6, 4.0)}, "Q"),
    "wide_bands": ("band 3-5, margin 8-15, T_set over the supported range", {"band": (3.0, 5.0), "margin": (8.0, 15.0)},
                   "Q"),
    "unit_F": ("the paper's grid with the unit renamed F (protocol iii's symbol, never in training)", {"grid": True},
               "F"),
    "unseen_units": ("the whole supported range, unit symbols of 1-3 letters never in the training pool",
                     {}, "unseen"),
    "hot_readings": ("T 150-250 degC, the declared range's hot end (past every safety limit), specs over the "
                     "supported range", {"T_range": (150.0, 250.0)}, "Q"),
    "cold_readings": ("T -100 to -50 degC, the declared range's cold end (past every safety limit), specs over the "
                      "supported range", {"T_range": (-100.0, -50.0)}, "Q"),
    "past_limits": ("T 10 degC or more past a safety limit, up to the declared range's ends, specs over the "
                    "supported range", {"past_limits": 10.0}, "Q"),
}


def family_states(name: str, n: int, seed: int = 7) -> dict[str, Any]:
    """Columns of n states of a generalization family from the `generalization` seed stream (no stage trains on it)."""
    if name not in FAMILIES:
        raise ValueError(f"generalization family={name!r}; allowed: {list(FAMILIES)}")
    _, kw, unit = FAMILIES[name]
    rng = rng_for(seed, "generalization")
    rng = np.random.default_rng([int(rng.integers(2**31)), list(FAMILIES).index(name)])
    kw = dict(kw)
    if kw.pop("grid", False):
        arr = sample_states(n, int(rng.integers(2**31)), "generalization", kinds=("paper", "feasible", "hard"))
    else:
        arr = sample_spec_states(n, rng, **kw)
    units = {"Q": ["Q"] * n, "F": ["F"] * n}.get(unit) or unseen_units(n, rng, unit_pool())
    cols = states_to_columns(arr, ["Q"], "compact", seed, units)
    cols["family"] = [name] * n
    return cols


def mixed_states(n: int, seed: int, stream: str, spec_fraction: float = 0.0, far_fraction: float = 0.05,
                 shift_fraction: float = 0.0, digit_strata: bool = False, **grid: Any) -> dict[str, np.ndarray]:
    """n labelled states: a share spec_fraction drawn over the whole supported range (`sample_spec_states`, with
    far_fraction of those anywhere in the range's T), the rest from the paper's grid (`sample_states` with the
    `grid` keyword arguments), shuffled together."""
    n_spec = int(round(n * spec_fraction))
    parts = []
    if n - n_spec:
        parts.append(sample_states(n - n_spec, seed, stream, **grid))
    rng = np.random.default_rng([int(rng_for(seed, stream).integers(2**31)), 77])
    if n_spec:
        parts.append(sample_spec_states(n_spec, rng, far_fraction=far_fraction, shift_fraction=shift_fraction,
                                        digit_strata=digit_strata))
    keys = [k for k in parts[0] if all(k in p for p in parts)]
    order = rng.permutation(n) if len(parts) > 1 else np.arange(n)
    return {k: np.concatenate([p[k] for p in parts])[order] for k in keys}


def draw_units(n: int, seed: int, units: Sequence[str] = ("Q",), pool_share: float = 0.0,
               pool_size: int = UNIT_POOL_SIZE) -> list[str]:
    """One unit symbol per row: from the training pool (never F) with probability pool_share, else from `units`."""
    rng = np.random.default_rng([seed, 31337])
    pool = unit_pool(pool_size)
    from_pool = rng.random(n) < pool_share
    base = rng.integers(0, len(units), n)
    picks = rng.integers(0, len(pool), n)
    return [pool[p] if fp else units[b] for fp, b, p in zip(from_pool, base, picks)]


def benchmark_rows(n: int, seed: int, band: float, safety_margin: float) -> list[dict[str, Any]]:
    """Protocol (ii)'s fixed states (the `benchmark` seed stream): the same for every model."""
    arr = sample_states(n, seed, "benchmark", band=band, safety_margin=safety_margin)
    return rows_from_columns(states_to_columns(arr, ["Q"], "compact", seed), ("T_set", *STATE_KEYS))
