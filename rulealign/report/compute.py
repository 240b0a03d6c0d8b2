"""The report's numbers, from saved per-step records and per-failure comparison records only.

Every number is recomputed here from `<eval>/<controller>/<run>/records` (never read from a
summary) and saved in `report.json`, so `eval/verify_report.py` can check each one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..metrics import summarize
from ..reprompting import summarize_comparison

PAPER = {
    "closed_loop_acc": "91.5 % (86.3–100 %)",
    "closed_loop_base_acc": "39.5 %",
    "closed_loop_irr": "95 % (re-mapping run; compare the feasible set)",
    "benchmark": {"GPT-4o": "93.07 % / 4.50 s / 0.16", "DeepSeek-V3": "98.47 % / 6.28 s / 0.09",
                  "SLM (Qwen2.5-1.5B GRPO)": "96.67 % / 3.84 s / 0.38"},
    "remap": {"format": "100 %", "acc": "74.1 %", "irr": "95 %"},
}


def load_runs(eval_dir: str | Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    from datasets import load_from_disk

    runs: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for rec_dir in sorted(Path(eval_dir).glob("*/*/records")):
        ctrl, run = rec_dir.parent.parent.name, rec_dir.parent.name
        runs.setdefault(ctrl, {})[run] = load_from_disk(str(rec_dir)).to_list()
    return runs


def load_comparisons(eval_dir: str | Path, reprompt_dir: str | Path | None = None,
                     ) -> tuple[list[dict[str, Any]], list[str]]:
    """Per-failure records of every reprompt comparison (protocol (i) replays and the held-out failures),
    and the controllers whose protocol (i) run had no wrong first answer to replay."""
    from datasets import load_from_disk

    folders = [(f, f.parent.name) for f in sorted(Path(eval_dir).glob("*/reprompt_compare"))]
    if reprompt_dir:
        folders.append((Path(reprompt_dir) / "comparison_heldout", None))
    records, empty = [], []
    for folder, ctrl in folders:
        summ = folder / "summary.json"
        if ctrl is not None and summ.is_file() and json.loads(summ.read_text()).get("n_failures") == 0:
            empty.append(ctrl)
        elif (folder / "comparison").is_dir():
            records += [{**r, "controller": ctrl} for r in load_from_disk(str(folder / "comparison")).to_list()]
    return records, empty


def reprompt_results(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (controller, source, arm, retry temperature): the comparison's rates, recomputed from its records."""

    results = []
    for ctrl in sorted({str(r["controller"]) for r in records}):
        sub = [r for r in records if str(r["controller"]) == ctrl]
        for res in summarize_comparison(sub)["results"]:
            results.append({**res, "controller": None if ctrl == "None" else ctrl})
    order = {"closed_loop": 0, "heldout_greedy": 1, "heldout_sampled": 2}
    arms = {"distilled": 0, "rule_teacher": 1, "api_teacher": 2, "empty": 9}
    results.sort(key=lambda r: (str(r["controller"]), order.get(r["source"], 5), r["retry_temperature"],
                                arms.get(r["arm"], 5), r["arm"]))
    return results


def split_set(records: list[dict[str, Any]], s: str) -> list[dict[str, Any]]:
    return [r for r in records if r.get("scenario_set") == s]


def compute(runs: dict[str, dict[str, list[dict[str, Any]]]]) -> dict[str, Any]:
    """All report numbers from records."""
    out: dict[str, Any] = {}
    for ctrl, rs in runs.items():
        out[ctrl] = {}
        for run, recs in rs.items():
            s = summarize(recs)
            sets = sorted({r["scenario_set"] for r in recs if r.get("scenario_set")})
            for st in sets:
                s[f"set:{st}"] = summarize(split_set(recs, st))
            out[ctrl][run] = s
    return out




ABLATION_ARMS = (("distilled", 0.0, "+ distilled reprompting"), ("distilled", 1.0, "+ distilled reprompting, sampled"),
                 ("rule_teacher", 0.0, "rule-teacher hints"), ("rule_teacher", 1.0, "rule-teacher hints, sampled"),
                 ("empty", 0.0, "plain retry, greedy"), ("empty", 1.0, "plain retry, sampled"))


def families_of(numbers: dict[str, Any], ctrl: str) -> dict[str, float]:
    gen = numbers.get(ctrl, {}).get("generalization", {})
    return {k[4:]: v["accuracy"] for k, v in gen.items() if k.startswith("set:")}


def ablation(numbers: dict[str, Any], comparisons: list[dict[str, Any]], stages: list[tuple[str, str]],
             main: str) -> list[dict[str, Any]]:
    """The stage ablation on the same scenarios and seeds: one row per stage controller (its protocol (i) run and
    generalization families), then `main`'s protocol (i) wrong first answers replayed with each reprompt arm:
    Acc after reprompting = (first-attempt passes + fixed) / steps, reprompts per step = retries / steps, fallback
    rate = unfixed / steps (all from the saved records)."""
    rows = []
    for label, ctrl in stages:
        if ctrl not in numbers:
            continue
        cl = numbers[ctrl].get("closed_loop")
        rows.append({"row": label, "controller": ctrl, "families": families_of(numbers, ctrl),
                     **({"n": cl["n"], "first_attempt_accuracy": cl["first_attempt_accuracy"],
                         "accuracy": cl["accuracy"], "avg_reprompts": cl["avg_reprompts"],
                         "fallback_rate": cl["fallback_rate"]} if cl else {})})
    cl = numbers.get(main, {}).get("closed_loop")
    if cl is None:
        return rows
    n = cl["n"]
    passes = round(cl["first_attempt_accuracy"] * n)
    wrong = n - passes
    for arm, temp, label in ABLATION_ARMS:
        recs = [r for r in comparisons if str(r.get("controller")) == main and r["source"] == "closed_loop"
                and r["arm"] == arm and float(r["retry_temperature"]) == temp]
        if wrong and len(recs) != wrong:
            continue  # this arm was not replayed (or not on every wrong first answer)
        fixed = sum(bool(r["fixed"]) for r in recs)
        rows.append({"row": label, "controller": main, "arm": arm, "retry_temperature": temp, "n": n,
                     "first_attempt_accuracy": cl["first_attempt_accuracy"], "accuracy": (passes + fixed) / n,
                     "avg_reprompts": sum(int(r["attempts"]) - 1 for r in recs) / n,
                     "fallback_rate": (wrong - fixed) / n, "wrong_first": wrong, "fixed": fixed})
    return rows


def training_numbers(dirs: list[str]) -> dict[str, dict[str, Any]]:
    """Held-out greedy accuracy before/after each training stage, from its saved per-state decisions."""
    out: dict[str, dict[str, Any]] = {}
    for d in dirs:
        acc = {}
        for tag in ("heldout_before", "heldout"):
            f = Path(d) / f"{tag}_decisions.jsonl"
            if f.is_file():
                recs = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
                ok = [r["agent_action"] == r["expert_action"] for r in recs]
                acc[tag] = (float(np.mean(ok)), len(ok), len(ok) - int(sum(ok)))
        if "heldout" in acc:
            a, n, err = acc["heldout"]
            out[Path(d).name] = {"n": n, "accuracy": a, "errors": err,
                                 "accuracy_before": acc["heldout_before"][0] if "heldout_before" in acc else None}
    return out


def trace_episode(records: list[dict[str, Any]], requested: int = -1) -> int:
    """The protocol (i) episode the execution-trace figure shows: the requested one; else the episode with the most
    reprompts or fallbacks (there is a correction to show); else a feasible-set episode that starts outside the band
    and then holds it best (reaching and latching), so the figure shows the controller at work."""
    if requested >= 0:
        return requested
    by_ep: dict[int, list[dict[str, Any]]] = {}
    for r in records:
        by_ep.setdefault(r["episode"], []).append(r)
    corrections = {e: sum(r["n_attempts"] - 1 + r["fallback"] for r in rs) for e, rs in by_ep.items()}
    if max(corrections.values(), default=0) > 0:
        return max(corrections, key=lambda e: (corrections[e], -e))
    feasible = {e: sorted(rs, key=lambda r: r["step"]) for e, rs in by_ep.items()
                if rs[0]["scenario_set"] == "feasible"}
    pool = feasible or {e: sorted(rs, key=lambda r: r["step"]) for e, rs in by_ep.items()}

    def score(rs: list[dict[str, Any]]) -> tuple[bool, float]:
        held = [bool(r["in_range"]) for r in rs[len(rs) // 5:]]
        return (not rs[0]["in_range"], sum(held) / max(len(held), 1))

    return max(pool, key=lambda e: (score(pool[e]), -e))
