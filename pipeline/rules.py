"""The expert rules (SPEC §2), i.e. the Heuristic Rule-Based Controller (HRBC).

Priority order, first match wins. All comparisons are made in integer tenths of the values as a
model is shown them (rounded to one decimal), so a perfect reader of the prompt can be exactly right.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .spec import RequirementSpec, to_tenths

# Rule ids in priority order, with the action each one takes (None: the latch keeps sign(a_prev)).
RULES: tuple[str, ...] = (
    "safety_high",
    "safety_low",
    "upper_band",
    "lower_band",
    "latch_heat",
    "latch_cool",
    "default",
)
RULE_ACTION: dict[str, int] = {
    "safety_high": -2,
    "safety_low": +2,
    "upper_band": -1,
    "lower_band": +1,
    "latch_heat": +1,
    "latch_cool": -1,
    "default": 0,
}
RULE_INDEX: dict[str, int] = {r: i for i, r in enumerate(RULES)}
LATCH_RULES = frozenset({"latch_heat", "latch_cool"})
ACTIONS: tuple[int, ...] = (-2, -1, 0, 1, 2)
_ACTION_OF_INDEX = np.array([RULE_ACTION[r] for r in RULES], dtype=np.int64)


def expert_rule_index_tenths(
    T: Any, T_low: Any, T_high: Any, T_safe_low: Any, T_safe_high: Any, a_prev: Any
) -> np.ndarray:
    """Index into RULES of the first rule that fires; every argument in integer tenths (a_prev in -2..2)."""
    T = np.asarray(T, dtype=np.int64)
    a_prev = np.asarray(a_prev, dtype=np.int64)
    conditions = [
        T >= np.asarray(T_safe_high),
        T <= np.asarray(T_safe_low),
        T > np.asarray(T_high),
        T < np.asarray(T_low),
        a_prev > 0,  # in band here, since the band rules did not fire
        a_prev < 0,
    ]
    return np.select(conditions, np.arange(6), default=6).astype(np.int64)


def expert_action_tenths(
    T: Any, T_low: Any, T_high: Any, T_safe_low: Any, T_safe_high: Any, a_prev: Any
) -> tuple[np.ndarray, np.ndarray]:
    """(action in -2..2, rule index) for states given in integer tenths."""
    idx = expert_rule_index_tenths(T, T_low, T_high, T_safe_low, T_safe_high, a_prev)
    return _ACTION_OF_INDEX[idx], idx


def expert_action(
    T: Any,
    T_set: Any,
    a_prev: Any,
    band: float = 2.0,
    safety_margin: float = 5.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(action, rule index) for float states; T and T_set are rounded to tenths first, as shown."""
    s = to_tenths(T_set)
    b, m = int(to_tenths(band)), int(to_tenths(safety_margin))
    return expert_action_tenths(to_tenths(T), s - b, s + b, s - m, s + m, a_prev)


def expert_action_for_spec(spec: RequirementSpec, T: float, a_prev: int) -> tuple[int, str]:
    """Scalar convenience: (action, rule id) for one state under a spec."""
    th = spec.thresholds_tenths
    a, idx = expert_action_tenths(
        to_tenths(T), th["T_low"], th["T_high"], th["T_safe_low"], th["T_safe_high"], a_prev
    )
    return int(a), RULES[int(idx)]


def rule_names(idx: np.ndarray) -> np.ndarray:
    """Rule ids (strings) for an array of rule indices."""
    return np.asarray(RULES, dtype=object)[np.asarray(idx, dtype=np.int64)]


class HRBC:
    """The expert controller as a policy: same call shape as the language-model agents' batch act."""

    name = "hrbc"

    def __call__(self, T_tenths: np.ndarray, thresholds: dict[str, np.ndarray], a_prev: np.ndarray):
        return expert_action_tenths(
            T_tenths,
            thresholds["T_low"],
            thresholds["T_high"],
            thresholds["T_safe_low"],
            thresholds["T_safe_high"],
            a_prev,
        )
