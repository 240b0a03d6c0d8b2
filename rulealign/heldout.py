"""Greedy held-out evaluation of a trainer stage's checkpoint: the test split, the generalization families, the
learning curve, and the reuse of decisions a checkpoint's own stage already saved."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

from .ruletable import default_table
from .states import PROMPT_KEYS

logger = logging.getLogger(__name__)
HELDOUT_COLUMNS = (*PROMPT_KEYS, "expert_action", "rule")


def heldout_columns(table: Any = None) -> tuple[str, ...]:
    """The columns a held-out row carries: what the prompt shows and the label (the default table's layout)."""
    if table is None or table is default_table():
        return HELDOUT_COLUMNS
    from .ruletable.rows import prompt_keys

    return (*prompt_keys(table), "expert_action", "rule")


def table_of(script_args: Any) -> Any:
    from .ruletable import table_named

    return table_named(getattr(script_args, "rules", "thermal"))


def heldout_rows(path: str, n: int, table: Any = None) -> list[dict[str, Any]]:
    from datasets import load_from_disk

    test = load_from_disk(path, keep_in_memory=True)["test"]
    return test.select(range(min(n, len(test)))).select_columns(list(heldout_columns(table))).to_list()


def evaluate_heldout(model: Any, tok: Any, rows: list[dict[str, Any]], batch_size: int = 256,
                     max_new_tokens: int = 160, prompt_style: str = "compact", table: Any = None) -> dict[str, Any]:
    from .agents import ActionAgent, TransformersBackend, greedy_accuracy

    was_training = model.training
    model.eval()
    agent = ActionAgent(TransformersBackend(model, tok, max_new_tokens=max_new_tokens, batch_size=batch_size),
                        prompt_style, table=table)
    res = greedy_accuracy(agent, rows)
    if was_training:
        model.train()
    return res


def write_heldout(out_dir: str | Path, res: dict[str, Any], rows: list[dict[str, Any]], extra: dict,
                  name: str = "heldout") -> None:
    from .artifacts import write_json_atomic, write_jsonl_atomic

    out_dir = Path(out_dir)
    summary = {k: v for k, v in res.items() if k != "decisions"} | extra
    write_jsonl_atomic(out_dir / f"{name}_decisions.jsonl",
                       ({**r, "completion": d.completion, "agent_action": d.action, "tokens": d.tokens}
                        for r, d in zip(rows, res["decisions"])))
    if name == "heldout":
        write_json_atomic(out_dir / "heldout_eval.json", summary)


def learning_curve_callback(tok: Any, rows: list[dict[str, Any]], every: int, out_file: Path, batch_size: int,
                            max_new_tokens: int, prompt_style: str = "compact", table: Any = None):
    from transformers import TrainerCallback

    class LearningCurve(TrainerCallback):
        """Held-out greedy accuracy against wall time (training time only; evaluation time excluded)."""

        def __init__(self) -> None:
            self.t0 = None
            self.eval_time = 0.0

        def on_train_begin(self, args, state, control, **kw):
            self.t0 = time.perf_counter()

        def on_step_end(self, args, state, control, model=None, **kw):
            if state.global_step % every or not state.is_world_process_zero:
                return
            t = time.perf_counter()
            train_seconds = t - self.t0 - self.eval_time
            res = evaluate_heldout(model, tok, rows, batch_size, max_new_tokens, prompt_style, table)
            self.eval_time += time.perf_counter() - t
            rec = {"step": state.global_step, "train_seconds": round(train_seconds, 2),
                   "accuracy": res["accuracy"], "format_rate": res["format_rate"]}
            with open(out_file, "a") as f:
                f.write(json.dumps(rec) + "\n")
            logger.info("learning curve: %s", rec)

    return LearningCurve()


def family_rows(name: str, n: int, seed: int = 7, table: Any = None) -> list[dict[str, Any]]:
    """Held-out rows of a generalization family (published in data/generalization when it is there; a rule table's
    own families are drawn from the `generalization` seed stream, rulealign.table_states)."""
    from .data import FAMILY_SEED, eval_set_path, load_eval_set
    from .states import family_states, rows_from_columns

    if table is not None and table is not default_table():
        import numpy as np

        from .ruletable.rows import to_columns
        from .table_states import family_states as table_family
        from .table_states import family_units

        s = table_family(table, name, n, seed)
        cols = to_columns(table, s, None, family_units(table, name, n, np.random.default_rng([seed, 99])))
        return [{k: cols[k][i] for k in cols} for i in range(n)]

    p = eval_set_path(f"generalization/{name}")
    if p.is_file() and seed == FAMILY_SEED:
        return load_eval_set(str(p))[:n]
    return rows_from_columns(family_states(name, n, seed), (*HELDOUT_COLUMNS, "T_set", "T_out"))


FAMILY_DECISIONS = "family_decisions.jsonl"


def same_states(saved: list[dict[str, Any]], rows: list[dict[str, Any]], table: Any = None) -> bool:
    """Saved decision records are of exactly these labelled states, in this order (what a reuse requires)."""
    cols = heldout_columns(table)
    return len(saved) == len(rows) and all(all(r[k] == s[k] for k in cols) for r, s in zip(saved, rows))


def evaluate_families(model: Any, tok: Any, script_args: Any, out_dir: str | Path | None = None,
                      ) -> dict[str, dict[str, Any]]:
    """Greedy accuracy and format rate per generalization family (script_args.eval_families). With `out_dir`, the
    per-state decisions go to its family_decisions.jsonl (the eval stage's generalization protocol reuses them)."""
    out, saved = {}, []
    table = table_of(script_args)
    for name in getattr(script_args, "eval_families", []) or []:
        rows = family_rows(name, script_args.eval_family_n, table=table)
        res = evaluate_heldout(model, tok, rows, script_args.eval_batch_size, script_args.max_new_tokens,
                               getattr(script_args, "prompt_style", "compact"), table)
        out[name] = {"n": res["n"], "accuracy": res["accuracy"], "format_rate": res["format_rate"],
                     "errors": res["errors"], "mean_tokens": res["mean_tokens"]}
        saved += [{**r, "family": name, "completion": d.completion, "agent_action": d.action, "tokens": d.tokens,
                   "latency_s": d.latency_s, "batch_size": min(len(rows), script_args.eval_batch_size)}
                  for r, d in zip(rows, res["decisions"])]
    if out_dir is not None and out:
        from .artifacts import write_jsonl_atomic

        write_jsonl_atomic(Path(out_dir) / FAMILY_DECISIONS, saved)
    return out


def saved_family_decisions(model_dir: str, families: list[str], n: int, prompt_style: str, max_new_tokens: int,
                           table: Any = None) -> dict[str, list[dict[str, Any]]] | None:
    """The greedy decisions a checkpoint's own stage saved on the first n states of each family, when it scored
    them the same way (prompt style, completion budget) and the states are today's published ones; else None."""
    from .artifacts import read_manifest

    d = Path(model_dir)
    m, f = read_manifest(d), d / FAMILY_DECISIONS
    if m is None or not f.is_file():
        return None
    old = (m.get("config") or {}).get("script") or {}
    if (old.get("prompt_style", "compact") != prompt_style or old.get("max_new_tokens") != max_new_tokens
            or int(old.get("eval_family_n") or 0) < n or not set(families) <= set(old.get("eval_families") or [])):
        return None
    by: dict[str, list[dict[str, Any]]] = {}
    for line in f.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            by.setdefault(r["family"], []).append(r)
    out = {}
    for name in families:
        recs, rows = by.get(name, [])[:n], family_rows(name, n, table=table)
        if not same_states(recs, rows, table):
            return None
        out[name] = recs
    return out


def format_families(fam: dict[str, dict[str, Any]]) -> str:
    return ", ".join(f"{k} {v['accuracy']:.4f} (format {v['format_rate']:.4f})" for k, v in fam.items())


def reuse_heldout(model_dir: str, script_args: Any, rows: list[dict[str, Any]],
                  ) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """The held-out evaluation a checkpoint's own stage already saved (decisions and per-family numbers), when it
    scored the same states the same way: (result, per_family). None when anything differs (then re-evaluate)."""
    from .agents import Decision, score_decisions
    from .artifacts import read_manifest

    d = Path(model_dir)
    m, f, ev = read_manifest(d), d / "heldout_decisions.jsonl", d / "heldout_eval.json"
    if m is None or not f.is_file() or not ev.is_file():
        return None
    old = (m.get("config") or {}).get("script") or {}
    same = ("rules", "eval_states", "eval_n", "prompt_style", "max_new_tokens", "eval_families", "eval_family_n")
    if any(old.get(k) != getattr(script_args, k, None) for k in same):
        return None
    table = table_of(script_args)
    recs = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
    if not same_states(recs, rows, table):
        return None
    dec = [Decision(r["completion"], r["agent_action"], int(r["tokens"]), 0.0) for r in recs]
    return score_decisions(recs, dec, table), json.loads(ev.read_text()).get("per_family") or {}
