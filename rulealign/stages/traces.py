"""Stage 2 (docs/method.md §6.2): teacher traces with rejection sampling.

The teacher writes reasoning + answer for N training states; a trace is kept only when its parsed
answer equals the expert action (traces whose answer disagrees with the rules are dropped).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..api_teacher import APITeacherConfig, TeacherError
from ..artifacts import check_replaceable, dataset_card, input_identity, is_fresh, push_dataset, save_dataset_dir
from ..ruletable import default_table, table_named
from ..ruletable.rows import state_keys, unit_of
from ..ruletable.text import parse_completion
from ..spec import copy_spec_range
from ..teachers import REASONING_STYLES, make_teacher

logger = logging.getLogger(__name__)
STATE_COLUMNS = ("T", "T_set", "T_low", "T_high", "T_safe_low", "T_safe_high", "T_out", "a_prev", "expert_action",
                 "rule", "unit")


def state_columns(table) -> tuple[str, ...]:
    """The columns of a state row the teacher reads (the default table's rows carry the ambient for the twin)."""
    if table is default_table():
        return STATE_COLUMNS
    return (*state_keys(table), "expert_action", "rule")


@dataclass
class TracesConfig:
    states: str = field(default="runs/states", metadata={"help": "States DatasetDict (its train split is used)."})
    rules: str = field(default="thermal", metadata={"help": "The rule table of the states (a file or a shipped name)."})
    out: str = field(default="runs/traces", metadata={"help": "Output folder."})
    n: int = field(default=5000, metadata={"help": "States to ask the teacher about (paper: ~5,000)."})
    teacher: str = field(default="rule", metadata={"help": "'rule' (built in) or 'api' (OpenAI-compatible)."})
    reasoning_style: str = field(default="digits", metadata={"help": f"Rule teacher style: {list(REASONING_STYLES)}."})
    seed: int = field(default=7, metadata={"help": "Row selection and phrasing seed."})
    hinted_fraction: float = field(default=0.0, metadata={
        "help": "Off by default (the paper's claim is zero-shot correction): add this share of extra rows whose "
                "prompt carries a rule-teacher Wait... hint, so the action agent learns to read hints."})
    hinted_completion: str = field(default="same", metadata={
        "help": "The hinted rows' completions: 'same' (the unhinted one: nothing in it depends on the hint), "
                "'acknowledge' (`Wait <rule>`, the rule the hint points at, then the rules' own lines) or 'follow' "
                "(`Wait <rule>` alone, then the answer: the agent acts on what a hint says). Other than 'same', the "
                "hints also say what the answer is not (`It is not X.`), as a failure's hint does."})
    push_to_hub: str | None = field(default=None, metadata={"help": "Hub dataset repo id to push to."})
    overwrite: bool = field(default=False, metadata={"help": "Rebuild even if a fresh artifact exists."})

    def __post_init__(self) -> None:
        if self.teacher not in ("rule", "api"):
            raise ValueError(f"teacher={self.teacher!r}; allowed: ['rule', 'api']")
        if self.reasoning_style not in REASONING_STYLES:
            raise ValueError(f"reasoning_style={self.reasoning_style!r}; allowed: {list(REASONING_STYLES)}")
        from ..teachers import check_hinted_completion

        check_hinted_completion(self.hinted_completion)
        if not 0.0 <= self.hinted_fraction <= 1.0:
            raise ValueError(f"hinted_fraction={self.hinted_fraction!r}; allowed: a number in [0, 1]")
        if self.n < 1:
            raise ValueError(f"n={self.n}; allowed: an integer >= 1")
        from ..ruletable import table_named

        table_named(self.rules)


def _add_hinted(ds, cfg: TracesConfig):
    """Extra rows whose user turn ends with a rule-teacher hint (as a failure would get): the same completion, or
    with `hinted_completion` acknowledge / follow the completion opening with the hint's rule and a hint that names
    a wrong rule as well."""
    from datasets import concatenate_datasets

    from ..teachers import RuleTeacher, format_completion, hinted_reasoning, with_hint_line, with_wrong_rules
    from ..text import with_hint

    rng = np.random.default_rng(cfg.seed + 1)
    k = int(round(cfg.hinted_fraction * len(ds)))
    pick = rng.permutation(len(ds))[:k].tolist()
    sub = ds.select(pick)
    table = table_named(cfg.rules)
    rows = sub.select_columns(list(state_columns(table))).to_list()
    marked = cfg.hinted_completion != "same"
    if marked:
        rows = with_wrong_rules(rows, cfg.seed + 2, table)
    hints = RuleTeacher(table=table).hints(rows, cfg.seed)

    def add(row, i):
        out = {"prompt": with_hint(row["prompt"], hints[i]), "hinted": True}
        if marked:
            msg = row["completion"][0]
            if cfg.hinted_completion == "follow":  # the hint's rule, then the answer: whatever the teacher's style
                content = format_completion(hinted_reasoning("", row["rule"], "follow", table), row["expert_action"],
                                            unit_of(table, row), table)
            elif "<think>" in msg["content"] and "</think>" in msg["content"]:
                content = with_hint_line(msg["content"], row["rule"], cfg.hinted_completion, table)
            else:
                raise ValueError(f"traces: hinted_completion={cfg.hinted_completion!r} opens the teacher's <think> "
                                 f"block with the hint's rule, and the {row['teacher']} teacher's trace has none; "
                                 "allowed here: 'same' or 'follow'")
            out["completion"] = [{**msg, "content": content}]
        return out

    return concatenate_datasets([ds, sub.map(add, with_indices=True)])


def _with_columns(ds, idx: np.ndarray, columns: dict[str, list]):
    """The rows `idx` of ds with `columns` appended, built in Arrow: `select(...).add_column` rewrote all rows through
    the Python writer, 16 s of a 60,000-row stage (the same rows, features and values)."""
    import pyarrow as pa
    from datasets import Dataset
    from datasets.table import InMemoryTable

    if ds._indices is not None:  # a view: its rows in order first
        ds = ds.flatten_indices()
    tbl = ds.data.table.take(pa.array(np.asarray(idx, dtype=np.int64)))
    for name, values in columns.items():
        tbl = tbl.append_column(name, pa.array(values))
    return Dataset(InMemoryTable(tbl))


def build_traces(cfg: TracesConfig, api: APITeacherConfig | None = None) -> Path:
    from datasets import DatasetDict, load_from_disk

    out = Path(cfg.out)
    key = {"traces": cfg, "api": api if cfg.teacher == "api" else None, "inputs": input_identity(cfg.states)}
    check_replaceable(out, "traces")
    if not cfg.overwrite and is_fresh(out, key):
        logger.info("traces: %s is up to date, skipping", out)
    else:
        if not Path(cfg.states).exists():
            raise FileNotFoundError(f"traces: states={cfg.states!r} does not exist; run `rulealign states` first")
        train = load_from_disk(cfg.states, keep_in_memory=True)["train"]  # no index cache inside the states
        n = min(cfg.n, len(train))
        if n < cfg.n:
            logger.warning("traces: only %d states available (asked for %d)", n, cfg.n)
        idx = np.random.default_rng(cfg.seed).permutation(len(train))[:n]
        rows = train.select(idx.tolist())
        table = table_named(cfg.rules)
        state_rows = rows.select_columns(list(state_columns(table))).to_list()
        teacher = make_teacher(cfg.teacher, cfg.reasoning_style, api, table)
        completions = teacher.traces(state_rows, cfg.seed)
        answered = sum(c is not None for c in completions)
        if answered < n:  # an outage is not a finished stage: write nothing final, resume from the cache
            raise TeacherError(f"traces: the {teacher.name} teacher answered {answered} of {n} requests; nothing "
                               f"was written to {out}. Rerun when the endpoint is back: answered requests are "
                               "cached and are not sent again")
        parsed = [parse_completion(table, c, unit_of(table, r)).action if c is not None else None
                  for c, r in zip(completions, state_rows)]
        keep = [p is not None and p == r["expert_action"] for p, r in zip(parsed, state_rows)]
        kept_idx = [i for i, k in enumerate(keep) if k]
        ds = _with_columns(train, idx[kept_idx], {
            "completion": [[{"role": "assistant", "content": completions[i]}] for i in kept_idx],
            "teacher": [teacher.name] * len(kept_idx), "hinted": [False] * len(kept_idx)})
        if cfg.hinted_fraction > 0 and len(ds):
            ds = _add_hinted(ds, cfg)
        kept = len(kept_idx) / max(n, 1)
        rules = np.array(ds["rule"]) if len(ds) else np.array([])
        stats = {"asked": n, "kept": len(kept_idx), "kept_fraction": round(kept, 4),
                 "answered": sum(c is not None for c in completions), "teacher": teacher.name,
                 **{f"share {r}": round(float((rules == r).mean()), 3) for r in sorted(set(rules.tolist()))}}
        card = dataset_card(
            "rulealign teacher traces",
            f"Reasoning + answer written by the `{teacher.name}` teacher for {n} training states; rejection "
            "sampling kept only traces whose parsed answer equals the expert action. Columns `prompt` and "
            "`completion` are chat messages (trl prompt-completion format); the state and its label ride along.",
            key, stats)
        save_dataset_dir(DatasetDict({"train": ds}), out, key, "traces", card, {"stats": stats},
                         also=lambda d: copy_spec_range(cfg.states, d))
        logger.info("traces: kept %d of %d (%.1f %%)", len(kept_idx), n, 100 * kept)
        print(f"traces: kept {len(kept_idx)} of {n} teacher traces ({100 * kept:.1f} %) -> {out}")
    if cfg.push_to_hub:
        from datasets import load_from_disk

        push_dataset(load_from_disk(str(out)), cfg.push_to_hub, out / "README.md")
    return out
