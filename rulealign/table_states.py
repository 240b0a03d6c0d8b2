"""States of any rule table for the stages: training/test splits and the held-out families of its declared ranges.

Training rows mix closed-loop trajectories of the table's plant under its expert rules (the states a controller
meets; a share of their previous actions redrawn, so every rule is met from every action) with states sampled over
every declared range (rulealign.ruletable.sample: near every threshold, inside every rule, anywhere in range).
Families are held out by seed stream (`generalization`): for each reading and each param, states at the low and
the high end of its declared range; far past the outer thresholds; unseen unit symbols where the table has a unit;
and the table's own `families:`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .ruletable import RuleTable
from .ruletable.engine import label
from .ruletable.rows import to_columns
from .ruletable.sample import END_SHARE, on_threshold, range_end, reading_pairs, sample_states
from .scenarios import rng_for

SOURCES = ("trajectory", "sampled")


def trajectory_states(table: RuleTable, n: int, rng: np.random.Generator, perturb_prev: float = 0.3,
                      params: dict[str, tuple[float, float]] | None = None) -> dict[str, np.ndarray] | None:
    """n states from expert rollouts of the table's plant (None when the table declares no linear plant)."""
    from .plants.table import linear_plant, rollout_expert, sample_episodes

    if table.plant.get("kind", "linear") != "linear" or not table.plant:
        return None
    plant = linear_plant(table)
    episodes = max(8, -(-n // plant.steps))
    r = rollout_expert(plant, sample_episodes(plant, episodes, rng, params), plant.steps, rng)
    pick = rng.choice(len(r["a_prev"]), size=n, replace=len(r["a_prev"]) < n)
    s = {k: v[pick].copy() for k, v in r.items() if k not in ("expert_action", "rule", "in_range")}
    redraw = rng.random(n) < perturb_prev
    s["a_prev"][redraw] = np.asarray(table.action_values)[rng.integers(0, len(table.actions), int(redraw.sum()))]
    s["expert_action"], s["rule"] = label(table, s)
    return s


def split_states(table: RuleTable, n: int, seed: int, stream: str, trajectory_fraction: float = 0.3,
                 perturb_prev: float = 0.3, **draws: Any) -> dict[str, np.ndarray]:
    """n labelled states of a split: trajectory_fraction from plant rollouts, the rest sampled over the ranges
    (`draws`: sample_states' keyword draws, far_fraction 0.1 unless given)."""
    draws.setdefault("far_fraction", 0.1)
    rng = rng_for(seed, stream)
    k = int(round(n * trajectory_fraction))
    parts, sources = [], []
    traj = trajectory_states(table, k, rng, perturb_prev) if k else None
    if traj is None:
        k = 0
    else:
        parts.append(traj)
        sources.append(np.zeros(k, dtype=np.int64))
    sampled = sample_states(table, n - k, rng, **draws)
    parts.append(sampled)
    sources.append(np.ones(n - k, dtype=np.int64))
    keys = [key for key in parts[-1] if all(key in p for p in parts)]
    order = rng.permutation(n)
    out = {key: np.concatenate([p[key] for p in parts])[order] for key in keys}
    out["source"] = np.concatenate(sources)[order]
    return out


def columns(table: RuleTable, s: dict[str, np.ndarray], units: list[str] | None, style: str) -> dict[str, Any]:
    extra = {"source": np.asarray(SOURCES, dtype=object)[s["source"]].tolist() if "source" in s else None,
             "on_threshold": on_threshold(table, s).tolist()}
    return to_columns(table, s, style, units, {k: v for k, v in extra.items() if v is not None})


# ------------------------------------------------------------------------------------------------
# held-out families of the declared ranges
# ------------------------------------------------------------------------------------------------
def families(table: RuleTable) -> dict[str, dict[str, Any]]:
    """name -> {"text", "params", "readings", "past", "unit"}: the held-out families of the table's ranges."""
    out: dict[str, dict[str, Any]] = {"sampled": {"text": "states sampled over every declared range, as in training "
                                                  "(held-out seed stream)"}}
    for q in table.readings:
        for which in ("low", "high"):
            out[f"{q.name}_{which}_end"] = {"text": f"{q.name} in the {which}est {END_SHARE:.0%} of its declared "
                                            f"range", "readings": {q.name: range_end(*q.range, which)}}
    for p in table.params:
        for which in ("low", "high"):
            out[f"{p.name}_{which}"] = {"text": f"{p.name} in the {which}est {END_SHARE:.0%} of its declared range",
                                        "params": {p.name: range_end(*p.range, which)}}
    out["past_limits"] = {"text": "every reading past its outermost threshold (toward the range's ends)",
                          "past": True}
    if table.unit is not None:
        out["unseen_units"] = {"text": "unit symbols of 1-3 letters never in the training pool", "unit": "unseen"}
    for name, spec in table.families.items():
        out[name] = {"text": str(spec.get("text", name)), **{k: v for k, v in spec.items() if k != "text"}}
    return out


def family_states(table: RuleTable, name: str, n: int, seed: int = 7) -> dict[str, np.ndarray]:
    fams = families(table)
    if name not in fams:
        raise ValueError(f"family {name!r} of rule table {table.name}; allowed: {list(fams)}")
    spec = fams[name]
    rng = np.random.default_rng([int(rng_for(seed, "generalization").integers(2**31)), list(fams).index(name)])
    params = {k: tuple(v) for k, v in (spec.get("params") or {}).items()}
    readings = {k: tuple(v) for k, v in (spec.get("readings") or {}).items()}
    s = sample_states(table, n, rng, params=params or None, readings=readings or None,
                      rule_fraction=0.0 if readings else 0.4)
    if spec.get("past"):
        _past_limits(table, s, rng)
    return s


def _past_limits(table: RuleTable, s: dict[str, np.ndarray], rng: np.random.Generator) -> None:
    """Move every reading beyond the outermost threshold it is compared with, to either end of its range."""
    for q, others in reading_pairs(table).items():
        others = [o for o in others if o in s]
        if not others:
            continue
        q_ = table.reading(q)
        lo, hi = int(round(q_.range[0] * q_.scale)), int(round(q_.range[1] * q_.scale))
        stack = np.stack([s[o] for o in others])
        top, bottom = stack.max(0), stack.min(0)
        up = rng.random(len(top)) < 0.5
        up = np.where(top + 1 > hi, False, np.where(bottom - 1 < lo, True, up))
        v_up = rng.integers(np.minimum(top + 1, hi), hi + 1)
        v_dn = rng.integers(lo, np.maximum(bottom - 1, lo) + 1)
        s[q] = np.where(up, v_up, v_dn)
    s["expert_action"], s["rule"] = label(table, s)


def family_units(table: RuleTable, name: str, n: int, rng: np.random.Generator) -> list[str] | None:
    if table.unit is None:
        return None
    if families(table)[name].get("unit") == "unseen":
        from .states import unit_pool, unseen_units

        return unseen_units(n, rng, unit_pool())
    return [table.unit] * n
