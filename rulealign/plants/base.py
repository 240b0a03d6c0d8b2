"""The plant interface every closed loop drives, and HRBC run on any plant in lockstep."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ..scenarios import Scenarios
from ..spec import thresholds_tenths, to_tenths
from .thermal import PlantParams, ThermalZones


@runtime_checkable
class Plant(Protocol):
    """B episodes of one plant, advanced in lockstep: what the loop, `simulate`, the profile, the evaluation
    protocols, `rulealign control` and the Gymnasium env drive (docs/method.md §1.1).

    `reset(scenarios)` starts one episode per scenario and returns the temperature each controller reads; `step(a)`
    applies one action in -2..2 per episode for one sample and returns the next reading. `ambient()` is the ambient
    temperature of the current step (NaN where the plant cannot tell), `actuator` what the plant last received in
    its own units (heater % for the TCLab; None: the action itself), and `close()` leaves the plant safe (heaters
    off); it is called on every exit. `twin` is the nominal thermal model the digital-twin validator rolls forward
    (None: the plant has none, and validator=twin is refused)."""

    name: str
    twin: PlantParams | None
    actuator: np.ndarray | None

    def reset(self, scenarios: Scenarios) -> np.ndarray: ...

    def step(self, actions: np.ndarray) -> np.ndarray: ...

    def ambient(self) -> np.ndarray: ...

    def close(self) -> None: ...


@dataclass
class Rollout:
    """Per-step arrays of a closed-loop run, each (B, steps). Temperatures are exact (not rounded)."""

    T: np.ndarray
    T_next: np.ndarray
    T_out: np.ndarray
    a_prev: np.ndarray
    action: np.ndarray
    rule: np.ndarray  # rule index of the expert on that state
    thresholds: dict[str, np.ndarray]  # (B,) each, in tenths
    actuator: np.ndarray | None = None  # what the plant received (heater %), None: the action itself


def rollout_hrbc(
    scenarios: Scenarios, band: float = 2.0, safety_margin: float = 5.0,
    plant: PlantParams | Plant | None = None,
) -> Rollout:
    """All episodes under the expert controller, advanced in lockstep (one array op per step) on `plant`
    (a `Plant`, or the thermal zone's parameters)."""
    from ..rules import expert_action_tenths

    pl = plant if isinstance(plant, Plant) else ThermalZones(plant)
    B, S = len(scenarios), scenarios.steps
    th = thresholds_tenths(scenarios.T_set, band, safety_margin)
    out = {k: np.empty((B, S), dtype=np.float64) for k in ("T", "T_next", "T_out")}
    ints = {k: np.empty((B, S), dtype=np.int64) for k in ("a_prev", "action", "rule")}
    actuator = None
    try:
        T, a_prev = np.asarray(pl.reset(scenarios), dtype=np.float64), np.zeros(B, dtype=np.int64)
        for t in range(S):
            a, idx = expert_action_tenths(to_tenths(T), th["T_low"], th["T_high"], th["T_safe_low"],
                                          th["T_safe_high"], a_prev)
            out["T_out"][:, t] = pl.ambient()
            T_next = np.asarray(pl.step(a), dtype=np.float64)
            if pl.actuator is not None:
                if actuator is None:
                    actuator = np.empty((B, S), dtype=np.float64)
                actuator[:, t] = pl.actuator
            out["T"][:, t], out["T_next"][:, t] = T, T_next
            ints["a_prev"][:, t], ints["action"][:, t], ints["rule"][:, t] = a_prev, a, idx
            T, a_prev = T_next, a
    finally:
        pl.close()
    return Rollout(out["T"], out["T_next"], out["T_out"], ints["a_prev"], ints["action"], ints["rule"], th,
                   actuator)


def in_range(T: np.ndarray, T_low_tenths: np.ndarray, T_high_tenths: np.ndarray) -> np.ndarray:
    """T_low <= T <= T_high, judged on T as shown (tenths), like the rules."""
    t = to_tenths(T)
    lo = np.asarray(T_low_tenths)[..., None] if np.ndim(T) > np.ndim(T_low_tenths) else T_low_tenths
    hi = np.asarray(T_high_tenths)[..., None] if np.ndim(T) > np.ndim(T_high_tenths) else T_high_tenths
    return (t >= lo) & (t <= hi)
