"""The requirement spec (SPEC §2): setpoint, band, safety margin, power unit and its symbol.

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


def to_tenths(x: Any) -> np.ndarray:
    """Round to the one-decimal value a model is shown, as an integer count of tenths."""
    return np.rint(np.asarray(x, dtype=np.float64) * 10.0).astype(np.int64)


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
