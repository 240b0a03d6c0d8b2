"""Episode scenarios (docs/method.md §1): initial temperature, setpoint and ambient trajectory, sampled from a
seed. Every random stream of the project is named in `STREAMS` so that training and evaluation never share one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .spec import to_tenths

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
    "visits": 9,  # the expert closed loop's episodes whose states the action agent answers (stages/visits.py)
    "profile_more": 10,  # the profile's further blocks of near-threshold states (max_threshold_states)
    "starts": 99,  # process noise of the cold/hot-start runs
}
SCENARIO_KINDS = ("paper", "feasible", "hard", "tclab")


def rng_for(seed: int, stream: str) -> np.random.Generator:
    if stream not in STREAMS:
        raise ValueError(f"unknown seed stream {stream!r}; allowed: {sorted(STREAMS)}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAMS[stream]]))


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
