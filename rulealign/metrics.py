"""docs/method.md §7 metrics, computed from per-step records only (so anyone can recompute them)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .records import OUTCOMES, is_static
from .rules import ACTIONS, RULES
from .text import parse_action

CONFUSION_COLS = [*ACTIONS, None]  # None: invalid


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def summarize(records: Sequence[dict[str, Any]], after: int = 100) -> dict[str, Any]:
    """Headline metrics of one run (one controller x one protocol)."""
    n = len(records)
    if n == 0:
        return {"n": 0}
    final = np.array([bool(r["final_correct"]) for r in records])
    first = np.array([bool(r["first_correct"]) for r in records])
    outcomes = [r["outcome"] for r in records]
    n_att = np.array([r["n_attempts"] for r in records])
    lat = np.array([r["latency_s"] for r in records], dtype=np.float64)
    tokens = np.array([r["tokens"] for r in records], dtype=np.float64)
    out: dict[str, Any] = {
        "n": n,
        "accuracy": float(final.mean()),
        "first_attempt_accuracy": float(first.mean()),
        "outcomes": {o: outcomes.count(o) for o in OUTCOMES},
        "avg_reprompts": float((n_att - 1).mean()),
        "fallback_rate": float(np.mean([r["fallback"] for r in records])),
        "latency_s": {"mean": float(lat.mean()), "p50": _pct(lat, 50), "p95": _pct(lat, 95), "p99": _pct(lat, 99),
                      "max": float(lat.max())},
        "tokens_per_decision": float(tokens.mean()),
        # decisions per second of wall time, each batched call's time shared by the decisions in it
        "throughput_per_s": float(n / sum(r["latency_s"] / max(int(r.get("batch_size", 1)), 1) for r in records))
        if lat.sum() > 0 else float("nan"),
        "leaked_hints": int(sum(r.get("leaked_hints", 0) for r in records)),
        "cached_share": float(np.mean([bool(r.get("cached", False)) for r in records])),
    }
    # format consistency: every attempt's completion parses with the prompt's unit
    total = ok = 0
    for r in records:
        for a in r["attempts"]:
            total += 1
            ok += parse_action(a["completion"], r.get("unit", "Q")) is not None
    out["format_consistency"] = ok / total if total else float("nan")
    rules = np.array([r["rule"] for r in records])
    out["per_rule_accuracy"] = {ru: float(final[rules == ru].mean()) for ru in RULES if (rules == ru).any()}
    out["per_rule_count"] = {ru: int((rules == ru).sum()) for ru in RULES if (rules == ru).any()}
    conf = np.zeros((len(ACTIONS), len(CONFUSION_COLS)), dtype=np.int64)
    for r in records:
        conf[ACTIONS.index(r["expert_action"]), CONFUSION_COLS.index(r["final_action"])] += 1
    out["confusion"] = conf.tolist()
    if not is_static(records[0]["protocol"]):
        ep = np.array([r["episode"] for r in records])
        step = np.array([r["step"] for r in records])
        inr = np.array([bool(r["in_range"]) for r in records])
        per_ep = [float(final[ep == e].mean()) for e in np.unique(ep)]
        out.update(
            episodes=int(len(per_ep)),
            per_episode_accuracy_min=float(min(per_ep)),
            per_episode_accuracy_max=float(max(per_ep)),
            in_range_rate=float(inr.mean()),
            in_range_rate_after=float(inr[step >= after].mean()) if (step >= after).any() else float("nan"),
        )
    return out


def in_range_of_rollout(T: np.ndarray, T_low_tenths: np.ndarray, T_high_tenths: np.ndarray,
                        after: int = 100) -> tuple[float, float]:
    from .plants.base import in_range

    ir = in_range(T, T_low_tenths, T_high_tenths)
    return float(ir.mean()), float(ir[:, after:].mean()) if ir.shape[1] > after else float("nan")
