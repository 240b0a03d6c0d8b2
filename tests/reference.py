"""An independent, deliberately plain reading of docs/method.md §2 (no numpy, no code shared with rulealign.rules)."""

from __future__ import annotations


def tenths(x: float) -> int:
    return int(round(float(x) * 10))


def reference_rule(T: float, T_low: float, T_high: float, T_safe_low: float, T_safe_high: float,
                   a_prev: int) -> tuple[int, str]:
    t, lo, hi, slo, shi = tenths(T), tenths(T_low), tenths(T_high), tenths(T_safe_low), tenths(T_safe_high)
    if t >= shi:
        return -2, "safety_high"
    if t <= slo:
        return 2, "safety_low"
    if t > hi:
        return -1, "upper_band"
    if t < lo:
        return 1, "lower_band"
    if a_prev > 0:
        return 1, "latch_heat"
    if a_prev < 0:
        return -1, "latch_cool"
    return 0, "default"
