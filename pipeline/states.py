"""The state: its keys, how states are sampled and labelled, and how they become dataset columns and rows.

A state is what the action agent is shown (T, the four thresholds, a_prev, the unit symbol), held in
integer tenths of the values as shown (docs/method.md §2); datasets store them as one-decimal floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .plant import PlantParams, rng_for, rollout_hrbc, sample_scenarios
from .rules import RULES, expert_action_tenths
from .spec import THRESHOLD_KEYS, thresholds_tenths, to_tenths
from .text import render_prompts

# What the agent is shown (the prompt's fields)
PROMPT_KEYS = ("T", *THRESHOLD_KEYS, "a_prev", "unit")
# A state as records and failure sets carry it (the ambient too: the digital twin needs it)
STATE_KEYS = ("T", *THRESHOLD_KEYS, "T_out", "a_prev", "unit")
# Temperature columns of a states dataset (one-decimal floats)
TEMPERATURE_KEYS = ("T", "T_set", *THRESHOLD_KEYS, "T_out")
SOURCES = ("trajectory", "threshold", "rebalance")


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

    which = rng.integers(0, 4, n_thr)
    thr_val = np.stack([th[name][thr_rows] for name in THRESHOLD_KEYS])[which, np.arange(n_thr)]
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


def _place_for_rule(rule: str, th: dict[str, np.ndarray], rng: np.random.Generator):
    """Temperatures (tenths) and a_prev that make `rule` fire, spread over its whole region."""
    k = len(th["T_low"])
    lo, hi, slo, shi = th["T_low"], th["T_high"], th["T_safe_low"], th["T_safe_high"]
    prev = rng.integers(-2, 3, k)
    if rule == "safety_high":
        T = shi + rng.integers(0, 101, k)
    elif rule == "safety_low":
        T = slo - rng.integers(0, 101, k)
    elif rule == "upper_band":
        T = rng.integers(hi + 1, shi)
    elif rule == "lower_band":
        T = rng.integers(slo + 1, lo)
    else:
        T = rng.integers(lo, hi + 1)
        if rule == "latch_heat":
            prev = rng.integers(1, 3, k)
        elif rule == "latch_cool":
            prev = -rng.integers(1, 3, k)
        else:
            prev = np.zeros(k, dtype=np.int64)
    return T, prev


def states_to_columns(arr: dict[str, np.ndarray], units: list[str], style: str, seed: int) -> dict[str, Any]:
    """Dataset columns: temperatures as one-decimal floats (exactly tenths/10), rule ids, chat prompts."""
    n = len(arr["T"])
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


