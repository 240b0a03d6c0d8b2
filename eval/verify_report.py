"""Recompute the report's numbers from the saved per-step records, independently of rulealign.metrics.

    python eval/verify_report.py --eval_dir runs/tiny-cpu/eval --report runs/tiny-cpu/report

Exits 1 (and lists the differences) when any number in report.json disagrees with the records.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path


def _percentile(xs: list[float], q: float) -> float:
    """Linear interpolation between closest ranks (numpy's default), written out."""
    xs = sorted(xs)
    pos = (len(xs) - 1) * q / 100
    lo = math.floor(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def recompute(recs: list[dict]) -> dict[str, float]:
    n = len(recs)
    out = {
        "n": n,
        "accuracy": sum(r["final_action"] == r["expert_action"] for r in recs) / n,
        "first_attempt_accuracy": sum(r["attempts"][0]["agent_action"] == r["expert_action"] for r in recs) / n,
        "avg_reprompts": sum(len(r["attempts"]) - 1 for r in recs) / n,
        "fallback_rate": sum(r["outcome"] == "failure" for r in recs) / n,
        "tokens_per_decision": sum(sum(a["tokens"] for a in r["attempts"]) for r in recs) / n,
        "latency_mean": statistics.fmean(r["latency_s"] for r in recs),
        "latency_max": max(r["latency_s"] for r in recs),
        **{f"latency_p{q}": _percentile([r["latency_s"] for r in recs], q) for q in (50, 95, 99)},
    }
    shared = sum(r["latency_s"] / max(int(r.get("batch_size", 1)), 1) for r in recs)
    if shared > 0:
        out["throughput_per_s"] = n / shared
    if recs[0].get("in_range") is not None:  # trajectories (static protocols carry None)
        inr = [r["T_low"] - 1e-9 <= round(r["T_exact"], 1) <= r["T_high"] + 1e-9 for r in recs]
        out["in_range_rate"] = sum(inr) / n
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--eval_dir", required=True)
    ap.add_argument("--report", required=True)
    ap.add_argument("--reprompt_dir", default=None, help="reprompt-stage folder (its comparison_heldout)")
    args = ap.parse_args()
    from datasets import load_from_disk

    numbers = json.loads((Path(args.report) / "report.json").read_text())
    bad, checked = [], 0
    loaded: dict[tuple[str, str], list[dict]] = {}  # (controller, run) -> records, read once
    for rec_dir in sorted(Path(args.eval_dir).glob("*/*/records")):
        ctrl, run = rec_dir.parent.parent.name, rec_dir.parent.name
        recs = loaded[(ctrl, run)] = load_from_disk(str(rec_dir)).to_list()
        groups = {"": recs}
        for s in sorted({r.get("scenario_set") for r in recs if r.get("scenario_set")}):
            groups[f"set:{s}"] = [r for r in recs if r.get("scenario_set") == s]
        for g, rs in groups.items():
            rep = numbers[ctrl][run] if not g else numbers[ctrl][run][g]
            mine = recompute(rs)
            rep_flat = {**rep, "latency_mean": rep["latency_s"]["mean"], "latency_max": rep["latency_s"]["max"],
                        **{f"latency_p{q}": rep["latency_s"][f"p{q}"] for q in (50, 95, 99)}}
            for k, v in mine.items():
                checked += 1
                if k not in rep_flat:
                    bad.append(f"{ctrl}/{run}/{g or 'all'} {k}: not in the report (records give {v})")
                elif not math.isclose(v, rep_flat[k], rel_tol=1e-9, abs_tol=1e-12):
                    bad.append(f"{ctrl}/{run}/{g or 'all'} {k}: report {rep_flat[k]} != records {v}")
    # reprompt comparisons: success rate per (failures, controller, arm, retry temperature)
    comp_dirs = sorted(Path(args.eval_dir).glob("*/reprompt_compare/comparison"))
    if args.reprompt_dir and (Path(args.reprompt_dir) / "comparison_heldout" / "comparison").is_dir():
        comp_dirs.append(Path(args.reprompt_dir) / "comparison_heldout" / "comparison")
    reported = {(r["source"], r["controller"], r["arm"], r["retry_temperature"]): r
                for r in numbers.get("_reprompt_compare", [])}
    replays_of: dict[str, list[dict]] = {}  # controller -> its protocol (i) replays, read once
    for d in comp_dirs:
        ctrl = d.parent.parent.name if d.parent.name == "reprompt_compare" else None
        groups: dict[tuple, list[dict]] = {}
        comp = load_from_disk(str(d)).to_list()
        if ctrl is not None:
            replays_of[ctrl] = comp
        for r in comp:
            groups.setdefault((r["source"], ctrl, r["arm"], r["retry_temperature"]), []).append(r)
        for k, rs in groups.items():
            rep = reported.get(k)
            mine = {"wrong_first": len(rs), "fixed": sum(r["fixed"] for r in rs),
                    "reprompt_success_rate": sum(r["fixed"] for r in rs) / len(rs),
                    "leaked_hints": sum(r["leaked_hints"] for r in rs)}
            for name, v in mine.items():
                checked += 1
                if rep is None or not math.isclose(v, rep[name], rel_tol=1e-9, abs_tol=1e-12):
                    bad.append(f"reprompt_compare {k} {name}: report {None if rep is None else rep[name]} "
                               f"!= records {v}")
    # the stage ablation: stage rows from their protocol (i) and generalization records, arm rows from the main
    # controller's protocol (i) records and the replays of its wrong first answers
    if numbers.get("_ablation"):
        replays = replays_of.get(numbers["_main"], [])
        for row in numbers["_ablation"]:
            cl = loaded.get((row["controller"], "closed_loop"), [])
            mine: dict[str, float] = {}
            if cl:
                n = len(cl)
                first = sum(r["attempts"][0]["agent_action"] == r["expert_action"] for r in cl)
                mine = {"n": n, "first_attempt_accuracy": first / n}
                if "arm" not in row:
                    mine.update(accuracy=sum(r["final_action"] == r["expert_action"] for r in cl) / n,
                                avg_reprompts=sum(len(r["attempts"]) - 1 for r in cl) / n,
                                fallback_rate=sum(r["outcome"] == "failure" for r in cl) / n)
                else:
                    rs = [r for r in replays if r["source"] == "closed_loop" and r["arm"] == row["arm"]
                          and float(r["retry_temperature"]) == row["retry_temperature"]]
                    fixed = sum(bool(r["fixed"]) for r in rs)
                    mine.update(accuracy=(first + fixed) / n, avg_reprompts=sum(int(r["attempts"]) - 1 for r in rs) / n,
                                fallback_rate=(n - first - fixed) / n, wrong_first=n - first, fixed=fixed)
            if "arm" not in row:
                gen = loaded.get((row["controller"], "generalization"), [])
                for fam in {r["scenario_set"] for r in gen if r.get("scenario_set")}:
                    fr = [r for r in gen if r["scenario_set"] == fam]
                    mine[f"family:{fam}"] = sum(r["final_action"] == r["expert_action"] for r in fr) / len(fr)
            rep = {**{k: v for k, v in row.items() if isinstance(v, (int, float)) and not isinstance(v, bool)},
                   **{f"family:{f}": v for f, v in row.get("families", {}).items()}}
            rep.pop("retry_temperature", None)
            for k in set(mine) | set(rep):
                checked += 1
                if k not in mine or k not in rep or not math.isclose(mine[k], rep[k], rel_tol=1e-9, abs_tol=1e-12):
                    bad.append(f"ablation {row['row']!r} {k}: report {rep.get(k)} != records {mine.get(k)}")
    print(f"verify_report: {checked} numbers checked, {len(bad)} differences")
    for b in bad:
        print("  " + b)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
