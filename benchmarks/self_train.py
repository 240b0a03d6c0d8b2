"""Self-training on reward-verified answers (ReST / STaR for the action agent): does the agent's own right answers
on fresh states teach it what more teacher data would, without a teacher?

The agent answers `--n` training states that the teacher's traces do not hold, greedily; an answer is kept when the
verified reward scores it `correct` (the right action through the rules' own reasoning lines, `action_verified`:
computed from the state, no teacher call). The states it gets wrong get up to `--samples` sampled tries (T = 1), the
first verified one kept. The output is a traces dataset (the same columns, `teacher: self` on the kept rows): the
teacher traces plus the kept rows (`--self_only`: the kept rows alone), shuffled, ready for the SFT stage's
`--train_data`:

    python benchmarks/self_train.py --model runs/budget/b5000/sft --traces runs/budget/b5000/traces \\
        --states runs/budget/states --n 20000 --out runs/self_train/b5000
    rulealign sft --config recipes/tiny-cpu-paper/sft.yaml --model_name_or_path runs/budget/b5000/sft \\
        --train_data runs/self_train/b5000 --eval_states runs/budget/states --output_dir runs/self_train/b5000_sft \\
        --max_steps 494 --build_tiny_model false --copy_warmup_steps 0 --warmup_steps 0 --learning_rate 2e-4 \\
        --curve_every 0

(the second command is benchmarks/budget.py's "+ the same minutes of SFT" arm at 5k with the self-written rows
added; README, Benchmarks, has what it gave). `stats.json` beside the dataset holds the counts and seconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

def verified(reward, rows: list[dict], completions: list[str]) -> np.ndarray:
    """True where the verified reward scores the completion `correct` (1.0 in its table)."""
    from rulealign.stages.traces import STATE_COLUMNS  # the state and ground-truth columns a reward reads

    kw = {k: [r[k] for r in rows] for k in STATE_COLUMNS}
    scores = reward(prompts=[r["prompt"] for r in rows],
                    completions=[[{"role": "assistant", "content": c}] for c in completions], **kw)
    return np.asarray(scores) == 1.0


def run(args) -> dict:
    import shutil

    import torch
    from datasets import Dataset, DatasetDict, concatenate_datasets, load_from_disk
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from rulealign.agents import ActionAgent, TransformersBackend
    from rulealign.artifacts import atomic_dir, write_json_atomic, write_manifest
    from rulealign.rewards import make_verified_action_reward

    t0 = time.perf_counter()
    torch.manual_seed(args.seed)
    tok = AutoTokenizer.from_pretrained(args.model)
    model = AutoModelForCausalLM.from_pretrained(args.model).eval()
    teacher = load_from_disk(args.traces)["train"]
    taught = {p[0]["content"] for p in teacher["prompt"]}
    states = load_from_disk(args.states)["train"]
    if args.start >= len(states):
        raise SystemExit(f"self_train: --start={args.start}; allowed: below the {len(states)} training states")
    pool = states.select(range(args.start, min(args.start + args.n, len(states)))).to_list()
    rows = [r for r in pool if r["prompt"][0]["content"] not in taught]  # states the teacher never wrote about
    reward = make_verified_action_reward()
    agent = ActionAgent(TransformersBackend(model, tok, max_new_tokens=args.max_new_tokens,
                                            batch_size=args.batch_size), args.prompt_style)
    with torch.no_grad():
        greedy = agent.act(rows, do_sample=False)
    ok = verified(reward, rows, [d.completion for d in greedy])
    right = float(np.mean([d.action == r["expert_action"] for d, r in zip(greedy, rows)]))
    kept = {int(i): greedy[i].completion for i in np.flatnonzero(ok)}
    print(f"self_train: greedy on {len(rows)} states: right {right:.4f}, verified {ok.mean():.4f} "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    others = [i for i in range(len(rows)) if not ok[i]]
    sampler = ActionAgent(TransformersBackend(model, tok, max_new_tokens=args.max_new_tokens,
                                              batch_size=args.batch_size, do_sample=True, temperature=1.0),
                          args.prompt_style)
    for s in range(args.samples):
        todo = [i for i in others if i not in kept]
        if not todo:
            break
        with torch.no_grad():
            dec = sampler.act([rows[i] for i in todo], do_sample=True, seed=args.seed + 1000 + s)
        for i, d, v in zip(todo, dec, verified(reward, [rows[i] for i in todo], [d.completion for d in dec])):
            if v:
                kept[i] = d.completion
        print(f"self_train: sampled try {s + 1}: {len(todo)} asked, {len(kept)} kept in all "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.self_only and not kept:  # an empty dataset saved by `datasets` cannot be loaded again
        raise SystemExit(f"self_train: kept no verified answer of {len(rows)} states (--self_only): nothing to write")
    mine = [{**rows[i], "completion": [{"role": "assistant", "content": c}], "teacher": "self", "hinted": False}
            for i, c in sorted(kept.items())]
    # from_dict, not from_list: an agent that verifies nothing keeps no rows, and from_list([]) has no columns
    own = Dataset.from_dict({k: [r[k] for r in mine] for k in teacher.features}, features=teacher.features)
    both = (own if args.self_only else concatenate_datasets([teacher, own])).shuffle(seed=args.seed)
    stats = {"states": len(rows), "greedy_right": right, "greedy_verified": int(ok.sum()), "others": len(others),
             "kept_by_sampling": sum(1 for i in others if i in kept), "kept": len(kept),
             "teacher_rows": 0 if args.self_only else len(teacher), "rows": len(both),
             "seconds": round(time.perf_counter() - t0, 1)}
    with atomic_dir(args.out, "self_train") as tmp:
        DatasetDict({"train": both}).save_to_disk(str(tmp))
        spec = Path(args.traces) / "spec_range.json"
        if spec.is_file():
            shutil.copy(spec, tmp / "spec_range.json")
        write_json_atomic(tmp / "stats.json", stats)
        write_manifest(tmp, vars(args), "self_train", {"stats": stats})
    print(f"self_train: kept {len(kept)} of {len(rows)} ({stats['kept_by_sampling']} by sampling); "
          f"{len(both)} rows -> {args.out}")
    return stats


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="the action agent (a checkpoint folder)")
    ap.add_argument("--traces", required=True, help="the teacher traces it was trained on (kept in the output)")
    ap.add_argument("--states", required=True, help="a states dataset: its train split gives the fresh states")
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=20000, help="training states answered")
    ap.add_argument("--start", type=int, default=30000,
                    help="first training state used (states the traces hold are skipped anyway)")
    ap.add_argument("--samples", type=int, default=2, help="sampled tries on the states answered wrong greedily")
    ap.add_argument("--prompt_style", default="compact")
    ap.add_argument("--max_new_tokens", type=int, default=160)
    ap.add_argument("--batch_size", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--self_only", action="store_true",
                    help="keep only the kept self-written rows, not the teacher's (self_train_rounds.py)")
    args = ap.parse_args(argv)
    for name in ("n", "batch_size", "max_new_tokens"):
        if getattr(args, name) < 1:
            ap.error(f"--{name}={getattr(args, name)}; allowed: an integer >= 1")
    for name in ("samples", "start"):
        if getattr(args, name) < 0:
            ap.error(f"--{name}={getattr(args, name)}; allowed: an integer >= 0")
    return run(args)


if __name__ == "__main__":
    main()
