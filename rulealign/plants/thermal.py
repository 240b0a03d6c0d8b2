"""The thermal zone (docs/method.md §1): a first-order energy balance, vectorised over episodes.

    T[t+1] = T[t] + dt/C * (UA * (T_out[t] - T[t]) + Q * a[t] + eps[t]),  eps ~ N(0, sigma_q^2)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..scenarios import Scenarios


@dataclass(frozen=True)
class PlantParams:
    C: float = field(default=20.0, metadata={"help": "Thermal capacity."})
    UA: float = field(default=0.5, metadata={"help": "Heat-loss coefficient to ambient."})
    Q: float = field(default=5.0, metadata={"help": "Base power unit of one action step."})
    sigma_q: float = field(default=0.5, metadata={"help": "Std of the process noise, in power units."})
    dt: float = field(default=1.0, metadata={"help": "Euler step."})

    def __post_init__(self) -> None:
        import math

        for name in ("C", "UA", "Q", "dt", "sigma_q"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"PlantParams.{name}={v!r}; allowed: a finite number")
        for name in ("C", "UA", "Q", "dt"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PlantParams.{name}={getattr(self, name)!r}; allowed: a number > 0")
        if not self.sigma_q >= 0:
            raise ValueError(f"PlantParams.sigma_q={self.sigma_q!r}; allowed: a number >= 0")
        if self.dt * self.UA / self.C >= 1:
            raise ValueError(f"PlantParams: dt*UA/C = {self.dt * self.UA / self.C:g}; allowed: < 1 (the explicit "
                             "Euler step overshoots the ambient otherwise); lower dt or UA, or raise C")


class ThermalPlant:
    """Advances B zones at once; `a` is the integer multiple of Q in {-2..2}."""

    def __init__(self, params: PlantParams | None = None) -> None:
        self.p = params or PlantParams()

    def drift(self, T: np.ndarray, T_out: np.ndarray, a: np.ndarray) -> np.ndarray:
        p = self.p
        return p.UA * (np.asarray(T_out) - T) + p.Q * np.asarray(a, dtype=np.float64)

    def nominal_step(self, T: np.ndarray, T_out: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Noise-free prediction (what the digital-twin validator rolls forward)."""
        return T + self.p.dt / self.p.C * self.drift(T, T_out, a)

    def step(self, T: np.ndarray, T_out: np.ndarray, a: np.ndarray, z: np.ndarray) -> np.ndarray:
        """One Euler step; `z` is standard-normal noise (eps = sigma_q * z), pre-drawn per scenario so
        that every controller run on the same scenarios sees the same disturbances."""
        T = np.asarray(T, dtype=np.float64)
        return T + self.p.dt / self.p.C * (self.drift(T, T_out, a) + self.p.sigma_q * np.asarray(z))


class ThermalZones:
    """The paper's thermal zone as a `Plant`: the scenario's ambient trajectory and pre-drawn process noise drive
    `ThermalPlant.step`, so every controller on the same scenarios sees the same disturbances."""

    name = "thermal"
    actuator = None

    def __init__(self, params: PlantParams | None = None) -> None:
        self.model = ThermalPlant(params)
        self.twin = self.model.p
        self._scn: Scenarios | None = None

    def reset(self, scenarios: Scenarios) -> np.ndarray:
        self._scn, self.t = scenarios, 0
        self.T = scenarios.T0.astype(np.float64).copy()
        return self.T

    def _check(self, what: str) -> Scenarios:
        if self._scn is None:
            raise RuntimeError(f"ThermalZones.{what}() before reset(): call reset(scenarios) first")
        if self.t >= self._scn.steps:
            raise RuntimeError(f"ThermalZones.{what}(): the scenarios have {self._scn.steps} steps, all taken")
        return self._scn

    def ambient(self) -> np.ndarray:
        return self._check("ambient").T_out[:, self.t]

    def step(self, actions: np.ndarray) -> np.ndarray:
        scn = self._check("step")
        self.T = self.model.step(self.T, scn.T_out[:, self.t], actions, scn.noise[:, self.t])
        self.t += 1
        return self.T

    def close(self) -> None:
        pass
