"""Does GRPO have a signal on the states a checkpoint gets wrong? Their sampled pass rate.

Reads the checkpoint's own held-out decisions (`heldout_decisions.jsonl`, written by the SFT and GRPO stages), takes
the states it answers wrong greedily and as many it answers right, samples `--k` completions of each at
`--temperature`, and prints per group the mean pass rate, the share with at least one correct sample (a GRPO group
of that size has a non-zero advantage only there) and the histogram of correct samples; the wrong states' rules and
a few of their greedy completions. Saves `<out>/pass_rate.json` with every state's count.

    python benchmarks/pass_rate.py --model runs/tiny-cpu-paper/sft            # ~1 min on the 2-core CPU
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

STATE = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "expert_action", "agent_action")


def run(args) -> dict:
    from rulealign.agents import ActionAgent, TransformersBackend

    path = Path(args.model) / "heldout_decisions.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path} does not exist: --model must be an SFT or GRPO stage folder with held-out scoring")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    wrong = [r for r in rows if r["agent_action"] != r["expert_action"]]
    right = [r for r in rows if r["agent_action"] == r["expert_action"]][: max(len(wrong), args.min_right)]
    agent = ActionAgent(TransformersBackend.from_path(args.model, do_sample=True, temperature=args.temperature,
                                                      batch_size=args.batch_size, max_new_tokens=160), "compact")
    result: dict = {"model": args.model, "k": args.k, "temperature": args.temperature, "groups": {}}
    for name, group in (("greedy-wrong", wrong), ("greedy-right", right)):
        if not group:
            continue
        dec = agent.act([r for r in group for _ in range(args.k)], do_sample=True, seed=args.seed)
        correct = [sum(dec[i * args.k + j].action == r["expert_action"] for j in range(args.k))
                   for i, r in enumerate(group)]
        g = {"n": len(group), "mean_pass_rate": sum(correct) / (len(group) * args.k),
             "share_with_a_correct_sample": sum(c > 0 for c in correct) / len(group),
             "histogram": dict(sorted(collections.Counter(correct).items())),
             "states": [{**{k: r[k] for k in STATE}, "rule": r["rule"], "correct_of_k": c}
                        for r, c in zip(group, correct)]}
        result["groups"][name] = g
        print(f"{name:>12}: {g['n']} states, mean pass rate {g['mean_pass_rate']:.3f}, "
              f"{g['share_with_a_correct_sample']:.1%} with >= 1 correct of {args.k}; correct-of-{args.k} histogram "
              + ", ".join(f"{k}:{v}" for k, v in g["histogram"].items()))
        if name == "greedy-wrong":
            print("   by rule: " + ", ".join(f"{k} {v}" for k, v in
                                             collections.Counter(r["rule"] for r in group).most_common()))
            for r in group[:3]:
                print("   ", {k: r[k] for k in STATE}, repr(r["completion"][:160]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "pass_rate.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"-> {out / 'pass_rate.json'}")
    return result


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--model", default="runs/tiny-cpu-paper/sft", help="An SFT or GRPO stage folder.")
    p.add_argument("--k", type=int, default=16, help="Samples per state (a GRPO group's size).")
    p.add_argument("--temperature", type=float, default=1.0)
    p.add_argument("--min_right", type=int, default=200, help="Greedy-right states sampled, at least.")
    p.add_argument("--batch_size", type=int, default=512)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="runs/benchmarks/pass_rate")
    return run(p.parse_args(argv))


if __name__ == "__main__":
    main()
