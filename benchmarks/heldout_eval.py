"""Greedy held-out accuracy of several checkpoints on the same, larger held-out set.

    python -m benchmarks.heldout_eval --models runs/tiny-cpu/sft runs/tiny-cpu/grpo --n 10000

States come from the `test` seed stream (disjoint from training), as the recipe's test split does;
per-state decisions are written to --out (JSONL per model) so the numbers can be recomputed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rulealign.agents import ActionAgent, TransformersBackend, greedy_accuracy
from rulealign.states import sample_states, states_to_columns


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", nargs="+", required=True)
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="runs/heldout_compare")
    ap.add_argument("--kinds", nargs="+", default=["paper", "feasible", "hard"],
                    help="scenario generators of the states (the tiny recipe's states.scenario_kinds)")
    args = ap.parse_args()
    arr = sample_states(args.n, args.seed, "test", kinds=tuple(args.kinds))
    cols = states_to_columns(arr, ["Q"], "compact", args.seed + 1)
    keys = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "expert_action", "rule", "unit")
    rows = [{k: cols[k][i] for k in keys} for i in range(args.n)]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base_err = None
    for m in args.models:
        res = greedy_accuracy(ActionAgent(TransformersBackend.from_path(m, "cpu", batch_size=512)), rows)
        with open(out / f"{Path(m).name}.jsonl", "w") as f:
            for r, d in zip(rows, res["decisions"]):
                f.write(json.dumps({**r, "agent_action": d.action, "completion": d.completion},
                                   default=lambda o: o.item()) + "\n")
        err = 1 - res["accuracy"]
        rel = "" if base_err is None else f", {100 * (base_err - err) / base_err:+.1f} % relative error reduction"
        base_err = err if base_err is None else base_err
        print(f"{m}: accuracy {res['accuracy']:.5f} ({res['errors']} errors of {args.n}){rel}")


if __name__ == "__main__":
    main()
