"""`rulealign act`: the action agent, greedy and batched, on a JSONL file of states."""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .models import check_device
from .spec import RequirementSpec, SpecError, validate_unit
from .text import PROMPT_STYLES

logger = logging.getLogger(__name__)
THRESHOLDS = ("T_low", "T_high", "T_safe_low", "T_safe_high")


@dataclass
class ActConfig:
    model: str = field(default="runs/tiny-cpu/grpo", metadata={"help": "Checkpoint folder or hub name."})
    rules: str = field(default="thermal", metadata={"help": "The rule table the agent follows (a file or a shipped "
                                                            "name); its states' fields are the table's."})
    input: str = field(default="states.jsonl", metadata={"help": "One JSON state per line."})
    output: str = field(default="actions.jsonl", metadata={"help": "One JSON decision per line."})
    batch_size: int = field(default=256, metadata={"help": "States per generate call."})
    max_new_tokens: int = field(default=160, metadata={"help": "Completion budget."})
    prompt_style: str = field(default="compact", metadata={"help": f"One of {list(PROMPT_STYLES)}."})
    band: float = field(default=2.0, metadata={"help": "Band used when a line gives T_set instead of thresholds."})
    safety_margin: float = field(default=5.0, metadata={"help": "Safety margin used with T_set."})
    device: str | None = field(default=None, metadata={"help": "cpu / cuda (default: cuda when available)."})
    strict: bool = field(default=False, metadata={"help": "Stop with an error when a state lies outside the spec "
                                                          "range the checkpoint was trained on (default: warn)."})
    overwrite: bool = field(default=False, metadata={"help": "Replace an existing output file (never the input)."})

    def __post_init__(self) -> None:
        if self.prompt_style not in PROMPT_STYLES:
            raise ValueError(f"prompt_style={self.prompt_style!r}; allowed: {list(PROMPT_STYLES)}")
        if self.max_new_tokens < 1:
            raise ValueError(f"max_new_tokens={self.max_new_tokens}; allowed: an integer >= 1 (about 60 for the tiny "
                             "model's reasoning)")
        check_device(self.device)
        if self.batch_size < 1:
            raise ValueError(f"batch_size={self.batch_size}; allowed: an integer >= 1")
        check_output_file(self.output, self.overwrite, protect=(self.input,))


def check_output_file(output: str, overwrite: bool, protect: tuple[str, ...] = ()) -> None:
    """An output file may be written only where nothing is lost: never over an input, never over a folder or a
    device, and over an existing file only with --overwrite."""
    out = Path(output)
    for p in protect:
        same = out.exists() and Path(p).exists() and os.path.samefile(out, p)
        if same or os.path.abspath(out) == os.path.abspath(p):
            raise ValueError(f"output={output!r} is the input {p!r}; allowed: another path (the input is never "
                             "replaced)")
    if out.exists() and not out.is_file():
        raise ValueError(f"output={output!r} exists and is not a regular file (a folder or a device); allowed: the "
                         "path of a file")
    if out.exists() and not overwrite:
        raise ValueError(f"output={output!r} exists; allowed: another path, or --overwrite true to replace it")


def _number(rec: dict, key: str, where: str) -> float:
    from .spec import MAX_ABS_VALUE

    v = rec.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > MAX_ABS_VALUE:
        raise ValueError(f"{where}: field {key!r}={v!r}; allowed: a finite number of magnitude <= {MAX_ABS_VALUE:g}")
    return float(v)


def normalize_state(rec: Any, where: str, band: float = 2.0, safety_margin: float = 5.0) -> dict[str, Any]:
    """A state line -> the docs/method.md §2 fields; accepts the four thresholds or T_set (+ band, safety_margin)."""
    if not isinstance(rec, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(rec).__name__}")
    out: dict[str, Any] = {"T": _number(rec, "T", where)}
    if all(k in rec for k in THRESHOLDS):
        out.update({k: _number(rec, k, where) for k in THRESHOLDS})
        if not out["T_safe_low"] < out["T_low"] <= out["T_high"] < out["T_safe_high"]:
            raise ValueError(f"{where}: thresholds T_safe_low={out['T_safe_low']}, T_low={out['T_low']}, "
                             f"T_high={out['T_high']}, T_safe_high={out['T_safe_high']}; allowed: T_safe_low < "
                             "T_low <= T_high < T_safe_high")
    elif "T_set" in rec:
        try:
            spec = RequirementSpec(T_set=_number(rec, "T_set", where),
                                   band=_number({"band": rec.get("band", band)}, "band", where),
                                   safety_margin=_number({"safety_margin": rec.get("safety_margin", safety_margin)},
                                                         "safety_margin", where))
        except SpecError as e:
            raise ValueError(f"{where}: {e}") from None
        out.update({k: getattr(spec, k) for k in THRESHOLDS})
    else:
        raise ValueError(f"{where}: give either all of {list(THRESHOLDS)} or 'T_set'")
    a_prev = rec.get("a_prev", 0)
    if isinstance(a_prev, bool) or a_prev not in (-2, -1, 0, 1, 2):
        raise ValueError(f"{where}: field 'a_prev'={a_prev!r}; allowed: -2, -1, 0, 1, 2")
    out["a_prev"] = int(a_prev)
    unit = rec.get("unit", "Q")
    try:
        out["unit"] = validate_unit(unit)
    except SpecError as e:
        raise ValueError(f"{where}: {e}") from None
    return out


def normalize_table_state(table: Any, rec: Any, where: str) -> dict[str, Any]:
    """A state line of a rule table -> its fields: every reading, and every threshold or else every param (the
    thresholds are then derived), a_prev (an action's value, default the table's start) and the unit symbol."""
    from .ruletable.engine import params_scaled, thresholds

    if not isinstance(rec, dict):
        raise ValueError(f"{where}: expected a JSON object, got {type(rec).__name__}")
    out: dict[str, Any] = {q.name: _number(rec, q.name, where) for q in table.readings}
    thr = [t.name for t in table.thresholds]
    params = [p.name for p in table.params]
    if all(k in rec for k in thr):
        out.update({k: _number(rec, k, where) for k in thr})
    elif params and all(k in rec for k in params):
        th = thresholds(table, params_scaled(table, {k: _number(rec, k, where) for k in params}))
        out.update({t.name: int(th[t.name]) / t.scale for t in table.thresholds})
    else:
        raise ValueError(f"{where}: give either all of the thresholds {thr} or all of the params {params} "
                         f"(rule table {table.name})")
    a_prev = rec.get("a_prev", table.value_of_action(table.start))
    if isinstance(a_prev, bool) or a_prev not in table.action_values:
        raise ValueError(f"{where}: field 'a_prev'={a_prev!r}; allowed: the action values "
                         f"{sorted(table.action_values)} of rule table {table.name}")
    out["a_prev"] = int(a_prev)
    if table.unit is not None:
        try:
            out["unit"] = validate_unit(rec.get("unit", table.unit))
        except SpecError as e:
            raise ValueError(f"{where}: {e}") from None
    return out


def read_states(path: str | Path, band: float = 2.0, safety_margin: float = 5.0,
                table: Any = None) -> list[dict[str, Any]]:
    rows = []
    if not Path(path).is_file():
        raise FileNotFoundError(f"input={str(path)!r}: no such file (one JSON state per line)")
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a UTF-8 text file (byte {e.start}); give one JSON state per line") from None
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}:{i}: not valid JSON ({e.msg})") from None
        rows.append(normalize_state(rec, f"{path}:{i}", band, safety_margin) if table is None
                    else normalize_table_state(table, rec, f"{path}:{i}"))
    if not rows:
        raise ValueError(f"{path}: no states (one JSON object per line, e.g. "
                         '{"T": 24.1, "T_set": 25.0, "a_prev": 0})')
    return rows


def run_act(cfg: ActConfig) -> Path:
    from .agents import ActionAgent, TransformersBackend
    from .ruletable import default_table, table_named
    from .ruletable.rows import expert_of

    table = table_named(cfg.rules)
    rows = read_states(cfg.input, cfg.band, cfg.safety_margin, None if table is default_table() else table)
    backend = TransformersBackend.from_path(cfg.model, cfg.device, max_new_tokens=cfg.max_new_tokens,
                                            batch_size=cfg.batch_size)
    agent = ActionAgent(backend, cfg.prompt_style, strict=cfg.strict, table=table)
    decisions = agent.act(rows, do_sample=False)
    from .artifacts import write_jsonl_atomic

    out = Path(cfg.output)
    records = []
    for r, d in zip(rows, decisions):
        expert, rule = expert_of(table, r)
        records.append({**r, "completion": d.completion, "agent_action": d.action, "tokens": d.tokens,
                        "latency_s": round(d.latency_s, 5), "batch_size": cfg.batch_size,
                        "expert_action": expert, "rule": rule})
    n_ok = sum(rec["agent_action"] == rec["expert_action"] for rec in records)
    write_jsonl_atomic(out, records)
    outside = (f"; {agent.outside['rows']} outside the trained spec range" if agent.outside else "")
    print(f"act: {len(rows)} states -> {out}; agreement with the expert rules {n_ok / max(len(rows), 1):.4f}{outside}")
    return out
