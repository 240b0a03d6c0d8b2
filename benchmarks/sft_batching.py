"""How much of an SFT step is padding? One batch of 64 traces against the same 64 split by length.

A step of 64 traces pads every row to the longest (the demo's traces: 100 tokens on average, a batch's longest
~139; measured: 8,032 tokens computed for 6,289 real, so ~22 % of a step is padding). transformers'
`train_sampling_strategy: batch_rebalance` keeps each optimizer step's set of rows (a shuffled block of
`per_device_train_batch_size * gradient_accumulation_steps`), sorts it by length and cuts it into
`gradient_accumulation_steps` micro-batches of balanced padded cost: the same gradient (the loss is divided by
the whole step's completion tokens, `num_items_in_batch`; tests/test_models_sft.py checks it), fewer padded
tokens, one forward per micro-batch.

Times optimizer steps (forward, loss, backward of every micro-batch, AdamW step) of each arm interleaved in
rounds of `--block` steps, so a change of host speed hits all arms alike; prints seconds per step, padded tokens
per step and the ratios. Saves `<out>/sft_batching.json`.

    python benchmarks/sft_batching.py                    # the demo's traces and tiny model (~4 min)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))  # sft_loss.bench_traces


def run(args) -> dict:
    import torch
    from sft_loss import bench_traces
    from transformers import AutoModelForCausalLM
    from trl import SFTConfig

    from rulealign.training import sft_trainer

    tok, ds = bench_traces(args)
    arms = {}
    for accum in args.accum:
        name = "one batch" if accum == 1 else f"batch_rebalance x{accum}"
        torch.manual_seed(0)
        model = AutoModelForCausalLM.from_pretrained(args.model).train()
        cfg = SFTConfig(output_dir=str(Path(args.out) / "trainer"), use_cpu=True, max_length=256, report_to="none",
                        per_device_train_batch_size=args.batch_size // accum, gradient_accumulation_steps=accum,
                        train_sampling_strategy="random" if accum == 1 else "batch_rebalance", dataset_num_proc=1,
                        seed=42, bf16=False, activation_checkpointing=False)  # as the recipes train
        trainer = sft_trainer(model=model, args=cfg, train_dataset=ds, processing_class=tok)
        trainer.create_optimizer_and_scheduler(num_training_steps=args.rounds * args.block)
        arms[name] = {"trainer": trainer, "batches": iter(trainer.get_train_dataloader()), "accum": accum,
                      "seconds": [], "padded_tokens": [], "real_tokens": [], "micro_batches": []}
    for r in range(args.rounds + 1):  # round 0 warms up and is not timed
        for arm in arms.values():
            tr = arm["trainer"]
            for _ in range(args.block):
                micro, n_items = tr.get_batch_samples(arm["batches"], arm["accum"], tr.args.device)
                tr.current_gradient_accumulation_steps = len(micro)
                t = time.perf_counter()
                for mb in micro:
                    tr.training_step(tr.model, mb, n_items)
                tr.optimizer.step()
                tr.optimizer.zero_grad()
                if r:
                    arm["seconds"].append(time.perf_counter() - t)
                    arm["padded_tokens"].append(sum(int(mb["input_ids"].numel()) for mb in micro))
                    arm["real_tokens"].append(sum(int(mb["attention_mask"].sum()) for mb in micro))
                    arm["micro_batches"].append([int(mb["input_ids"].shape[0]) for mb in micro])
    base = next(iter(arms))
    result = {"traces": args.traces, "model": args.model, "batch_size": args.batch_size,
              "steps_timed_per_arm": args.rounds * args.block, "threads": torch.get_num_threads(), "arms": {}}
    for name, arm in arms.items():
        n = len(arm["seconds"])
        result["arms"][name] = {
            "gradient_accumulation_steps": arm["accum"], "seconds_per_step": sum(arm["seconds"]) / n,
            "padded_tokens_per_step": sum(arm["padded_tokens"]) / n,
            "real_tokens_per_step": sum(arm["real_tokens"]) / n,
            "seconds": arm["seconds"], "micro_batch_rows": arm["micro_batches"]}
    ref = result["arms"][base]["seconds_per_step"]
    for name, arm in result["arms"].items():
        arm["speedup"] = ref / arm["seconds_per_step"]
        print(f"{name:>20}: {arm['seconds_per_step']:.3f} s per step of {args.batch_size} traces, "
              f"{arm['padded_tokens_per_step']:.0f} padded tokens for {arm['real_tokens_per_step']:.0f} real "
              f"({arm['speedup']:.2f}x)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sft_batching.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"-> {out / 'sft_batching.json'}")
    return result


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--traces", default="runs/tiny-cpu/traces")
    p.add_argument("--model", default="runs/tiny-cpu/tiny-model", help="A model folder (the untrained tiny model).")
    p.add_argument("--batch_size", type=int, default=64, help="Rows per optimizer step (every arm).")
    p.add_argument("--accum", type=int, nargs="+", default=[1, 2, 4],
                   help="Micro-batches per step; 1 is the plain batch the others are compared against.")
    p.add_argument("--rounds", type=int, default=6, help="Timed rounds; each arm runs --block steps per round.")
    p.add_argument("--block", type=int, default=5)
    p.add_argument("--out", default="runs/benchmarks/sft_batching")
    return run(p.parse_args(argv))


if __name__ == "__main__":
    main()
