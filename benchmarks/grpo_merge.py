"""What `merge_identical` and `loss_buckets` save in a GRPO step, on the batches a real round trains on.

Runs a short GRPO run with the given stage arguments (`merge_identical` off, `loss_buckets` 1) and keeps every batch
its loss saw (after `skip_zero_advantage`, when set). Then times trl's loss and its backward pass on each kept batch
as it is, cut by `training.merge_identical_rows`, and merged then run in `--buckets` length buckets
(`training.length_buckets`), interleaved batch by batch in `--rounds` rounds (the first not timed), so a change of
host speed hits every arm alike. Prints the rows and padded cells (rows x columns) each arm trains, the mean seconds
per batch, the ratio to trl's batches, and the largest difference of each arm's gradient from trl's relative to the
gradient's size (both cuts are exact up to rounding; tests/test_grpo.py trains the same weights both ways). Saves
`<out>/grpo_merge.json`.

    python benchmarks/grpo_merge.py --out runs/bench/grpo_merge -- \\
        --config recipes/tiny-cpu-paper/grpo.yaml --model_name_or_path runs/tiny-cpu-paper/sft \\
        --output_dir runs/bench/grpo_merge/run --prompt_source train_data --hinted_prompt_share 0 \\
        --verified_bonus 1 --symbol_shuffle true --skip_zero_advantage true --epsilon_high 100 \\
        --sampler_refresh_steps 6 --sampler_reuse true --sampler_ratio true --sampler_greedy_first true \\
        --generation_kwargs '{"temperature":0.5}' --num_generations 2 --per_device_train_batch_size 256 \\
        --generation_batch_size 256 --prompt_pool 256 --max_steps 6 --eval_n 0 --eval_family_n 0 \\
        --learning_rate 2e-4 --save_steps 1000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    cut = argv.index("--") if "--" in argv else len(argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/bench/grpo_merge")
    ap.add_argument("--rounds", type=int, default=3, help="timed rounds over the kept batches (one more untimed)")
    ap.add_argument("--buckets", type=int, nargs="*", default=[2, 3, 4],
                    help="loss_buckets arms, each on the merged batch")
    args = ap.parse_args(argv[:cut])
    import torch
    from trl import GRPOConfig, GRPOTrainer, ModelConfig

    from rulealign.cli import setup_logging
    from rulealign.commands import make_parser
    from rulealign.stages import grpo
    from rulealign.training import length_buckets, merge_identical_rows

    setup_logging()
    parser = make_parser((grpo.GRPOScriptArguments, GRPOConfig, ModelConfig))
    script_args, training_args, model_args = parser.parse_args_and_config(argv[cut + 1:])
    if script_args.merge_identical or script_args.loss_buckets > 1:
        raise SystemExit("grpo_merge: leave --merge_identical off and --loss_buckets 1; the benchmark compares the "
                         "arms itself")
    if Path(training_args.output_dir).exists():
        raise SystemExit(f"grpo_merge: --output_dir {training_args.output_dir} exists; pass a new folder (the run "
                         "must train, not resume)")
    real = GRPOTrainer._compute_loss
    kept: list[tuple] = []

    def spy(self, model, inputs):
        if model.training:
            kept.append((self, model, {k: (v.detach().clone() if isinstance(v, torch.Tensor) else v)
                                       for k, v in inputs.items()}))
        return real(self, model, inputs)

    GRPOTrainer._compute_loss = spy
    try:
        grpo.run_grpo(script_args, training_args, model_args)
    finally:
        GRPOTrainer._compute_loss = real
    if not kept:
        raise SystemExit("grpo_merge: the run trained no batch")
    base = "as trl batches them"
    arms = {base: lambda x: [x], "merge_identical": lambda x: [merge_identical_rows(x)]}
    for b in args.buckets:
        arms[f"merge + loss_buckets {b}"] = lambda x, b=b: length_buckets(merge_identical_rows(x), b)
    res = {name: {"rows": 0, "cells": 0, "seconds": []} for name in arms}
    worst = {name: 0.0 for name in arms}
    for r in range(args.rounds + 1):
        for trainer, model, inputs in kept:
            grads = {}
            for name, cut_rows in arms.items():
                parts = cut_rows(inputs)
                model.zero_grad(set_to_none=True)
                t0 = time.perf_counter()
                sum(real(trainer, model, x) for x in parts).backward()
                dt = time.perf_counter() - t0
                if r:
                    res[name]["seconds"].append(dt)
                else:
                    res[name]["rows"] += sum(x["completion_ids"].size(0) for x in parts)
                    res[name]["cells"] += sum(x["completion_ids"].size(0)
                                              * (x["prompt_ids"].size(1) + x["completion_ids"].size(1))
                                              for x in parts)
                    grads[name] = torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])
            if not r:
                a = grads[base]
                for name, g in grads.items():
                    worst[name] = max(worst[name], float((a - g).abs().max() / a.abs().max().clamp_min(1e-12)))
    total = {name: sum(v["seconds"]) / len(v["seconds"]) for name, v in res.items()}
    result = {"batches": len(kept), "rows": {n: v["rows"] for n, v in res.items()},
              "cells": {n: v["cells"] for n, v in res.items()},
              "seconds_per_batch": {n: round(s, 4) for n, s in total.items()},
              "speedup": {n: round(total[base] / s, 3) for n, s in total.items()},
              "max_relative_gradient_difference": worst, "rounds": args.rounds,
              "args": argv[cut + 1:]}
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "grpo_merge.json").write_text(json.dumps(result, indent=2))
    for n in arms:
        print(f"{n:>26}: {res[n]['rows']:5d} rows, {res[n]['cells']:8d} cells in {len(kept)} batches, "
              f"{total[n]:.3f} s a batch (loss + backward), {result['speedup'][n]:.2f}x, largest gradient "
              f"difference {worst[n]:.1e} of the gradient's largest entry")
    print(f"-> {Path(args.out) / 'grpo_merge.json'}")


if __name__ == "__main__":
    main()
