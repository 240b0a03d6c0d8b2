"""Held-out checks of a checkpoint through `rulealign act` (greedy, batched), on states no stage trains on:

- `hard`: states of HRBC trajectories from the `hard` scenario generator (setpoints near the ambient
  limits, fast ambient swings), as visited (no threshold placement, no redrawn a_prev);
- `on_threshold`: states whose temperature lies exactly on one of the four thresholds, uniform a_prev.

Both come from the `test` seed stream (training uses `train` only). The states and the decisions are
written under --out, so every number can be recomputed from them.

    python -m benchmarks.act_check --model runs/tiny-cpu/sft --out runs/act_check
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def write_states(path: Path, arr: dict, n: int) -> None:
    keys = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high")
    with path.open("w") as f:
        for i in range(n):
            rec = {k: int(arr[k][i]) / 10 for k in keys}
            rec["a_prev"] = int(arr["a_prev"][i])
            f.write(json.dumps(rec) + "\n")


def main() -> None:
    from rulealign.cli import main as cli
    from rulealign.states import sample_states

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", nargs="+", default=["runs/tiny-cpu/sft"])
    ap.add_argument("--out", default="runs/act_check")
    ap.add_argument("--n_hard", type=int, default=1500)
    ap.add_argument("--n_threshold", type=int, default=500)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sets = {
        "hard": sample_states(args.n_hard, args.seed, "test", threshold_fraction=0.0, perturb_prev=0.0,
                              kinds=("hard",), min_rule_share=0.0),
        "on_threshold": sample_states(args.n_threshold, args.seed, "test", threshold_fraction=1.0,
                                      on_threshold_share=1.0, kinds=("paper", "feasible", "hard")),
    }
    rows = []
    for name, arr in sets.items():
        n = len(arr["T"])
        write_states(out / f"{name}.jsonl", arr, n)
        for model in args.model:
            dec = out / f"{name}__{Path(model).name}.jsonl"
            cli(["act", "--model", model, "--input", str(out / f"{name}.jsonl"), "--output", str(dec),
                 "--overwrite", "true"])
            recs = [json.loads(x) for x in dec.read_text().splitlines() if x.strip()]
            acc = sum(r["agent_action"] == r["expert_action"] for r in recs) / len(recs)
            rows.append((name, model, len(recs), acc))
    print(f"{'states':<14} {'model':<28} {'n':>6} {'accuracy':>9}")
    for name, model, n, acc in rows:
        print(f"{name:<14} {model:<28} {n:>6} {100 * acc:>8.2f}%")


if __name__ == "__main__":
    main()
