"""The simulated plant a rule table declares in its `plant:` section (kind `linear`, the default).

Each reading x follows, per step,

    x[t+1] = x[t] + leak * (ambient - x[t]) + sum over actuators k of gain[k] * u_k + disturbance + noise,

clipped to its declared range, where u_k is what the action's `drive` sets actuator k to. Per episode, the start
value, the ambient and the disturbance of every reading are drawn uniformly from their `[low, high]` (a number is
a fixed value), and the spec params from their declared ranges (or a recipe's narrower ones). The state the agent
is shown is every reading rounded to its decimals, the thresholds of the episode's params and the previous
action; `in_range` (a condition over readings and thresholds) is what the closed loop's in-range rate counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..ruletable import RuleTable
from ..ruletable.engine import condition_holds, label, thresholds
from ..ruletable.expr import ExprError, names_in, parse_condition
from ..ruletable.sample import sample_params
from ..ruletable.schema import RuleTableError

READING_KEYS = ("start", "ambient", "leak", "drive", "disturbance", "noise")


def _pair(table: str, where: str, v: Any) -> tuple[float, float]:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v), float(v)
    if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v):
        lo, hi = float(v[0]), float(v[1])
        if lo <= hi:
            return lo, hi
    raise RuleTableError(table, where, f"{v!r}", "a number or [low, high] with low <= high")


@dataclass(frozen=True)
class ReadingModel:
    name: str
    start: tuple[float, float]
    ambient: tuple[float, float]
    leak: float
    drive: dict[str, float]
    disturbance: tuple[float, float]
    noise: float


@dataclass(frozen=True)
class LinearPlant:
    table: RuleTable
    steps: int
    readings: tuple[ReadingModel, ...]
    in_range: Any  # parsed condition, or None

    @property
    def actuators(self) -> tuple[str, ...]:
        return tuple(sorted({k for a in self.table.actions for k in a.drive}))


def linear_plant(table: RuleTable) -> LinearPlant:
    """The table's `plant:` section, checked (errors name the entry and the field)."""
    name = table.path.rsplit("/", 1)[-1] or table.name
    d = dict(table.plant)
    kind = d.pop("kind", "linear")
    if kind != "linear":
        raise RuleTableError(name, "plant.kind", f"{kind!r} is not a linear plant", "linear")
    unknown = sorted(set(d) - {"steps", "readings", "in_range"})
    if unknown:
        raise RuleTableError(name, f"plant.{unknown[0]}", "unknown field", "kind, steps, readings, in_range")
    steps = d.get("steps", 300)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise RuleTableError(name, "plant.steps", f"{steps!r}", "an integer >= 1")
    raw = d.get("readings") or {}
    actuators = {k for a in table.actions for k in a.drive}
    models = []
    for q in table.readings:
        r = raw.get(q.name)
        where = f"plant.readings.{q.name}"
        if not isinstance(r, dict):
            raise RuleTableError(name, where, "missing", "start, ambient, leak, drive, disturbance, noise")
        bad = sorted(set(r) - set(READING_KEYS))
        if bad:
            raise RuleTableError(name, f"{where}.{bad[0]}", "unknown field", ", ".join(READING_KEYS))
        drive = r.get("drive") or {}
        for k in drive:
            if k not in actuators:
                raise RuleTableError(name, f"{where}.drive.{k}", "no action drives this actuator",
                                     f"actuators of the actions' drive: {sorted(actuators)}")
        start = _pair(name, f"{where}.start", r.get("start", list(q.range)))
        models.append(ReadingModel(q.name, start, _pair(name, f"{where}.ambient", r.get("ambient", 0.0)),
                                   float(r.get("leak", 0.0)), {k: float(v) for k, v in drive.items()},
                                   _pair(name, f"{where}.disturbance", r.get("disturbance", 0.0)),
                                   float(r.get("noise", 0.0))))
    extra = sorted(set(raw) - {q.name for q in table.readings})
    if extra:
        raise RuleTableError(name, f"plant.readings.{extra[0]}", "not a reading of the table",
                             ", ".join(q.name for q in table.readings))
    cond = None
    if d.get("in_range") is not None:
        try:
            cond = parse_condition(d["in_range"])
        except ExprError as e:
            raise RuleTableError(name, "plant.in_range", str(e), "a condition over readings and thresholds") from None
        bad = names_in(cond) - set(table.shown)
        if bad:
            raise RuleTableError(name, "plant.in_range", f"unknown name {sorted(bad)[0]!r}",
                                 f"readings and thresholds: {list(table.shown)}")
    return LinearPlant(table, steps, tuple(models), cond)


@dataclass
class Episodes:
    """A batch of episodes: each one's params (integers as shown), start, ambient and disturbance per reading."""

    params: dict[str, np.ndarray]
    start: dict[str, np.ndarray]
    ambient: dict[str, np.ndarray]
    disturbance: dict[str, np.ndarray]

    @property
    def n(self) -> int:
        return len(next(iter(self.start.values())))


def sample_episodes(plant: LinearPlant, n: int, rng: np.random.Generator,
                    params: dict[str, tuple[float, float]] | None = None) -> Episodes:
    def u(rng_pair: tuple[float, float]) -> np.ndarray:
        return rng.uniform(rng_pair[0], rng_pair[1], n)

    p = sample_params(plant.table, n, rng, params)
    return Episodes(p, {m.name: u(m.start) for m in plant.readings}, {m.name: u(m.ambient) for m in plant.readings},
                    {m.name: u(m.disturbance) for m in plant.readings})


def shown(plant: LinearPlant, x: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {q.name: np.rint(x[q.name] * q.scale).astype(np.int64) for q in plant.table.readings}


def step(plant: LinearPlant, x: dict[str, np.ndarray], actions: np.ndarray, eps: Episodes,
         rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The readings one step later under the action values `actions` (one per episode)."""
    table = plant.table
    drive = {k: np.zeros(len(actions)) for k in plant.actuators}
    for a in table.actions:
        m = actions == a.value
        for k, v in a.drive.items():
            drive[k][m] = v
    out = {}
    for m, q in zip(plant.readings, table.readings):
        v = x[m.name] + m.leak * (eps.ambient[m.name] - x[m.name]) + eps.disturbance[m.name]
        for k, g in m.drive.items():
            v = v + g * drive[k]
        if m.noise:
            v = v + rng.normal(0.0, m.noise, len(v))
        out[m.name] = np.clip(v, q.range[0], q.range[1])
    return out


def in_range(plant: LinearPlant, s: dict[str, np.ndarray]) -> np.ndarray:
    if plant.in_range is None:
        return np.ones(len(s["a_prev"]), dtype=bool)
    return np.asarray(condition_holds(plant.table, plant.in_range, s), dtype=bool)


def rollout_expert(plant: LinearPlant, eps: Episodes, steps: int, rng: np.random.Generator,
                   ) -> dict[str, np.ndarray]:
    """The expert (HRBC) controlling every episode for `steps` steps: integer states (episodes x steps, flattened
    step-major per episode), their labels and in-range flags."""
    table = plant.table
    th = thresholds(table, eps.params)
    x = {k: v.copy() for k, v in eps.start.items()}
    prev = np.full(eps.n, table.value_of_action(table.start), dtype=np.int64)
    frames = []
    for _ in range(steps):
        s = {**shown(plant, x), **th, **eps.params, "a_prev": prev}
        a, idx = label(table, s)
        frames.append({**s, "expert_action": a, "rule": idx, "in_range": in_range(plant, s)})
        x = step(plant, x, a, eps, rng)
        prev = a
    return {k: np.stack([f[k] for f in frames], axis=1).reshape(-1) for k in frames[0]}
