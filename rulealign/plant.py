"""The thermal zone (docs/method.md §1): a first-order energy balance, vectorised over episodes.

    T[t+1] = T[t] + dt/C * (UA * (T_out[t] - T[t]) + Q * a[t] + eps[t]),  eps ~ N(0, sigma_q^2)

Scenarios (initial temperature, setpoint, ambient trajectory) are sampled from a seed; every
random stream of the project is named in `STREAMS` so that training and evaluation never share one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from .spec import thresholds_tenths, to_tenths

# Named, disjoint seed streams: a stage draws from np.random.SeedSequence([seed, STREAMS[name]]).
STREAMS: dict[str, int] = {
    "train": 0,  # training states / traces / GRPO prompts
    "test": 1,  # held-out states (SFT / GRPO accuracy)
    "eval": 2,  # protocol (i) and (iii) scenarios
    "benchmark": 3,  # protocol (ii) fixed state set
    "profile": 4,  # error profiling (hard scenarios)
    "heldout_failures": 5,  # failures the agents never trained on
    "feasible": 7,  # the feasible scenario set
    "generalization": 8,  # the generalization families' held-out states
    "starts": 99,  # process noise of the cold/hot-start runs
}
SCENARIO_KINDS = ("paper", "feasible", "hard", "tclab")


def rng_for(seed: int, stream: str) -> np.random.Generator:
    if stream not in STREAMS:
        raise ValueError(f"unknown seed stream {stream!r}; allowed: {sorted(STREAMS)}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAMS[stream]]))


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


@dataclass
class Scenarios:
    """B scenarios: initial temperature, setpoint (rounded to tenths, as shown), ambient trajectory
    (B, steps) and standard-normal process noise (B, steps)."""

    T0: np.ndarray
    T_set: np.ndarray
    T_out: np.ndarray
    noise: np.ndarray
    kind: str = "paper"

    def __len__(self) -> int:
        return len(self.T0)

    @property
    def steps(self) -> int:
        return self.T_out.shape[1]

    def subset(self, idx) -> Scenarios:
        idx = np.atleast_1d(idx)
        return Scenarios(self.T0[idx], self.T_set[idx], self.T_out[idx], self.noise[idx], self.kind)


def _ambient(
    rng: np.random.Generator,
    base: np.ndarray,
    amplitude: np.ndarray,
    steps: int,
    walk_std: float,
    period_range: tuple[float, float] = (100.0, 500.0),
    lo: float = -20.0,
    hi: float = 40.0,
) -> np.ndarray:
    n = len(base)
    period = rng.uniform(*period_range, n)
    phase = rng.uniform(0, 2 * np.pi, n)
    t = np.arange(steps)
    sinus = amplitude[:, None] * np.sin(2 * np.pi * t[None, :] / period[:, None] + phase[:, None])
    walk = np.cumsum(rng.normal(0.0, walk_std, (n, steps)), axis=1)
    return np.clip(base[:, None] + sinus + walk, lo, hi)


def sample_scenarios(n: int, steps: int = 500, seed: int = 0, stream: str = "eval", kind: str = "paper") -> Scenarios:
    """Randomised scenarios from a named seed stream.

    kind="paper":    T0 ~ U[0,45], T_set ~ U[0,40], T_out base ~ U[-20,40] + sinusoid (amp U[0,5],
                     period U[100,500]) + random walk, clipped to [-20, 40] (docs/method.md §1).
    kind="feasible": T_set ~ U[10,30], T_out base T_set + U[-6,6], amplitude <= 2 (docs/method.md §7).
    kind="hard":     setpoints near the ambient limits, fast ambient swings, starts outside the
                     safety envelope (error profiling, docs/method.md §6.5).
    kind="tclab":    the Temperature Control Lab: cold starts at the lab's ambient (T0 = T_out = 21 degC, constant),
                     T_set ~ U[30, 55] (what its heater reaches with margin to spare); `noise` is the sensor's
                     (docs/method.md §1.1).
    """
    if kind not in SCENARIO_KINDS:
        raise ValueError(f"scenario kind={kind!r}; allowed: {list(SCENARIO_KINDS)}")
    if n < 1 or steps < 1:
        raise ValueError(f"n={n}, steps={steps}; allowed: integers >= 1")
    rng = rng_for(seed, stream)
    if kind == "paper":
        T0 = rng.uniform(0, 45, n)
        T_set = rng.uniform(0, 40, n)
        T_out = _ambient(rng, rng.uniform(-20, 40, n), rng.uniform(0, 5, n), steps, 0.05)
    elif kind == "feasible":
        T0 = rng.uniform(0, 45, n)
        T_set = rng.uniform(10, 30, n)
        T_out = _ambient(rng, T_set + rng.uniform(-6, 6, n), rng.uniform(0, 2, n), steps, 0.02)
    elif kind == "tclab":
        T_set = rng.uniform(30, 55, n)
        T0 = np.full(n, 21.0)
        T_out = np.full((n, steps), 21.0)
    else:  # hard
        T_set = np.where(rng.random(n) < 0.5, rng.uniform(0, 6, n), rng.uniform(34, 40, n))
        far = rng.uniform(6, 15, n) * np.where(rng.random(n) < 0.5, -1, 1)
        T0 = np.clip(T_set + far, -10, 55)
        T_out = _ambient(rng, rng.uniform(-20, 40, n), rng.uniform(3, 10, n), steps, 0.15, (30.0, 120.0))
    T_set = to_tenths(T_set) / 10.0
    noise = rng.standard_normal((n, steps))
    return Scenarios(T0=T0, T_set=T_set, T_out=T_out, noise=noise, kind=kind)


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
    from .rules import expert_action_tenths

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
