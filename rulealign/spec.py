"""The requirement spec (docs/method.md §2): setpoint, band, safety margin, power unit and its symbol.

Everything a model is shown is rounded to one decimal, and the labels are computed from those
rounded values, so the spec stores its temperatures in integer tenths as well as floats.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# A unit symbol is one letter or a short word; never a digit, a sign, or something the answer
# grammar uses ("<", ">", "/", whitespace), so "+2F" can be parsed back unambiguously.
_UNIT_RE = re.compile(r"^[A-Za-z][A-Za-z_]{0,11}$")


class SpecError(ValueError):
    """A requirement spec field has a value outside what is allowed."""

    def __init__(self, field_name: str, value: Any, allowed: str) -> None:
        self.field_name = field_name
        self.value = value
        self.allowed = allowed
        super().__init__(f"invalid requirement spec: {field_name}={value!r}; allowed: {allowed}")


MAX_ABS_VALUE = 1e6  # degC; anything larger is an input error, not a temperature


def _refused(bad: Any) -> ValueError:
    return ValueError(f"value {bad!r}; allowed: a finite number of magnitude <= {MAX_ABS_VALUE:g} (degC)")


def to_tenths(x: Any) -> np.ndarray:
    """Round to the one-decimal value a model is shown, as an integer count of tenths.
    Non-finite values and magnitudes beyond MAX_ABS_VALUE are refused (they would overflow int64)."""
    if type(x) is float or type(x) is int or isinstance(x, (np.floating, np.integer)):  # one value: no array work
        f = float(x)
        if not (math.isfinite(f) and abs(f) <= MAX_ABS_VALUE):
            raise _refused(f)
        return np.array(round(f * 10.0), dtype=np.int64)  # round() is round-half-even on the same double, as rint
    a = np.asarray(x, dtype=np.float64)
    if a.size and not (np.isfinite(a).all() and np.abs(a).max() <= MAX_ABS_VALUE):
        raise _refused(a.flat[int(np.flatnonzero(~(np.isfinite(a) & (np.abs(a) <= MAX_ABS_VALUE)))[0])])
    return np.rint(a * 10.0).astype(np.int64)


THRESHOLD_KEYS = ("T_low", "T_high", "T_safe_low", "T_safe_high")


def thresholds_tenths(T_set: Any, band: float, safety_margin: float) -> dict[str, Any]:
    """The four thresholds in integer tenths from setpoint(s), band and margin (the one place they are derived).
    Setpoint, band and margin are each rounded to tenths first, as shown."""
    s = to_tenths(T_set)
    b, m = int(to_tenths(band)), int(to_tenths(safety_margin))
    return {"T_low": s - b, "T_high": s + b, "T_safe_low": s - m, "T_safe_high": s + m}


@dataclass(frozen=True)
class RequirementSpec:
    """What the expert asks for: keep T in [T_set - band, T_set + band], never outside the safety margin."""

    T_set: float = field(default=25.0, metadata={"help": "Setpoint in degC (shown rounded to 0.1)."})
    band: float = field(default=2.0, metadata={"help": "Half-width of the target band in degC, > 0."})
    safety_margin: float = field(
        default=5.0, metadata={"help": "Distance from T_set to the safety limits in degC, > band."}
    )
    Q: float = field(default=5.0, metadata={"help": "Base power unit of one action step, > 0."})
    unit: str = field(default="Q", metadata={"help": "Symbol of the action unit in prompts and answers."})

    def __post_init__(self) -> None:
        for name in ("T_set", "band", "safety_margin", "Q"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SpecError(name, v, "a finite number")
        if not -100.0 <= self.T_set <= 200.0:
            raise SpecError("T_set", self.T_set, "a temperature in [-100, 200] degC")
        if self.band <= 0:
            raise SpecError("band", self.band, "a number > 0")
        if to_tenths(self.band) <= 0:
            raise SpecError("band", self.band, "a number >= 0.1 (values are compared in tenths)")
        if self.safety_margin <= self.band:
            raise SpecError("safety_margin", self.safety_margin, f"a number > band ({self.band})")
        if self.Q <= 0:
            raise SpecError("Q", self.Q, "a number > 0")
        if not isinstance(self.unit, str) or not _UNIT_RE.match(self.unit):
            raise SpecError(
                "unit",
                self.unit,
                "one letter or a word of up to 12 letters/underscores starting with a letter "
                "(no digits, signs or spaces), e.g. 'Q' or 'F'",
            )

    # Thresholds in integer tenths: the one source of truth for labels.
    @property
    def set_tenths(self) -> int:
        return int(to_tenths(self.T_set))

    @property
    def thresholds_tenths(self) -> dict[str, int]:
        return {k: int(v) for k, v in thresholds_tenths(self.T_set, self.band, self.safety_margin).items()}

    @property
    def T_low(self) -> float:
        return self.thresholds_tenths["T_low"] / 10

    @property
    def T_high(self) -> float:
        return self.thresholds_tenths["T_high"] / 10

    @property
    def T_safe_low(self) -> float:
        return self.thresholds_tenths["T_safe_low"] / 10

    @property
    def T_safe_high(self) -> float:
        return self.thresholds_tenths["T_safe_high"] / 10

    def replace(self, **changes: Any) -> RequirementSpec:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RequirementSpec:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise SpecError(unknown[0], d[unknown[0]], f"one of the fields {sorted(known)}")
        return cls(**d)

    @classmethod
    def from_yaml(cls, path: str | Path) -> RequirementSpec:
        import yaml

        with open(path, encoding="utf-8") as f:
            d = yaml.safe_load(f) or {}
        if not isinstance(d, dict):
            raise SpecError("<file>", str(path), "a YAML mapping of spec fields")
        return cls.from_dict(d.get("spec", d))


def validate_unit(unit: str) -> str:
    """Validate a unit symbol on its own (used for datasets whose rows carry the unit)."""
    RequirementSpec(unit=unit)
    return unit


# --------------------------------------------------------------------------------------------
# The supported spec range (docs/method.md §2): what a trained agent is meant to follow
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SpecRange:
    """A range of specs and states: setpoint, band, margin in (band, margin_max], unit symbols of
    unit_letters ASCII letters, temperatures in T. Checks work on rows with the four thresholds."""

    T_set: tuple[float, float] = (-30.0, 120.0)
    band: tuple[float, float] = (0.5, 5.0)
    margin_max: float = 15.0
    unit_letters: tuple[int, int] = (1, 3)
    T: tuple[float, float] = (-100.0, 250.0)

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SpecRange:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def violations(self, rows: Any) -> dict[str, int]:
        """How many rows fall outside the range, per field (T_set, band, safety_margin, symmetry, unit, T)."""

        rows = list(rows)
        if not rows:
            return {}
        t = {k: to_tenths([r[k] for r in rows]) for k in ("T", *THRESHOLD_KEYS)}
        two_set = t["T_low"] + t["T_high"]
        band2, margin2 = t["T_high"] - t["T_low"], t["T_safe_high"] - t["T_safe_low"]
        lo, hi = (int(x) for x in to_tenths(self.T_set))
        b_lo, b_hi = (int(x) for x in to_tenths(self.band))
        m_hi = int(to_tenths(self.margin_max))
        T_lo, T_hi = (int(x) for x in to_tenths(self.T))
        n_lo, n_hi = self.unit_letters
        units = [str(r.get("unit", "Q")) for r in rows]
        masks = {
            "T_set": (two_set < 2 * lo) | (two_set > 2 * hi),
            "band": (band2 < 2 * b_lo) | (band2 > 2 * b_hi),
            "safety_margin": (margin2 <= band2) | (margin2 > 2 * m_hi),
            "symmetry": two_set != t["T_safe_low"] + t["T_safe_high"],
            "unit": np.array([not (n_lo <= len(u) <= n_hi and u.isascii() and u.isalpha()) for u in units]),
            "T": (t["T"] < T_lo) | (t["T"] > T_hi),
        }
        out = {k: int(m.sum()) for k, m in masks.items() if m.any()}
        if out:
            out["rows"] = int(np.logical_or.reduce(list(masks.values())).sum())
        return out

    def describe(self) -> str:
        return (f"T_set in [{self.T_set[0]:g}, {self.T_set[1]:g}] degC, band in [{self.band[0]:g}, {self.band[1]:g}], "
                f"safety margin in (band, {self.margin_max:g}], unit symbols of {self.unit_letters[0]}-"
                f"{self.unit_letters[1]} ASCII letters, T in [{self.T[0]:g}, {self.T[1]:g}] degC")


SUPPORTED_RANGE = SpecRange()
# The paper's grid (T_set 0-40, band 2, margin 5, unit Q): what a checkpoint trained on it alone follows.
PAPER_GRID = SpecRange(T_set=(0.0, 40.0), band=(2.0, 2.0), margin_max=5.0, unit_letters=(1, 1), T=(-20.0, 60.0))
SPEC_RANGE_FILE = "spec_range.json"


def read_spec_range(folder: str | Path) -> SpecRange | None:
    """The spec range a checkpoint (or artifact) was trained on, from its spec_range.json (None: not recorded)."""
    import json

    p = Path(folder) / SPEC_RANGE_FILE
    return SpecRange.from_dict(json.loads(p.read_text())) if p.is_file() else None


def write_spec_range(folder: str | Path, rng: SpecRange) -> None:
    import json

    Path(folder).mkdir(parents=True, exist_ok=True)
    (Path(folder) / SPEC_RANGE_FILE).write_text(json.dumps(rng.to_dict(), indent=2) + "\n")


def copy_spec_range(src: str | Path, dst: str | Path) -> None:
    """Carry the spec range of an input artifact to what is made from it (states -> traces -> checkpoints)."""
    rng = read_spec_range(src)
    if rng is not None:
        write_spec_range(dst, rng)
