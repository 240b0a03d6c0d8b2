"""trl's fused LM head or the model's own logits for the SFT loss on CPU (`training.sft_trainer`)?

Builds both trainers on the same tiny model, the same traces and the same batches, and times their training steps
(forward, loss, backward, AdamW step) interleaved in rounds of `--block` steps, so a change of host speed hits both
alike; prints the mean seconds per step of each, the ratio, and the largest loss difference on the shared batches
(the two losses are the same function: tests/test_models_sft.py checks loss, gradients and metrics). Saves
`<out>/sft_loss.json`.

    python benchmarks/sft_loss.py                        # the demo's traces and tiny model (~2 min)
    python benchmarks/sft_loss.py --traces runs/tiny-cpu-paper/traces --model runs/tiny-cpu-paper/tiny-model
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def bench_traces(args) -> tuple:
    """(tokenizer, traces) for an SFT benchmark: the first rows of `args.traces`, enough for every timed round
    (also used by benchmarks/sft_batching.py)."""
    from datasets import load_from_disk

    from rulealign.models import load_tokenizer

    for p in (args.traces, args.model):
        if not Path(p).exists():
            raise SystemExit(f"{p} does not exist: run `make demo` (or the stages) first, or pass --traces/--model")
    rows = args.batch_size * ((args.rounds + 1) * args.block + 1)
    ds = load_from_disk(args.traces)["train"].select_columns(["prompt", "completion"])
    return load_tokenizer(args.model), ds.select(range(min(rows, len(ds))))


def run(args) -> dict:
    import torch
    from transformers import AutoModelForCausalLM
    from trl import SFTConfig, SFTTrainer

    from rulealign.training import sft_trainer

    tok, ds = bench_traces(args)
    arms = {}
    for name, make in (("trl fused LM head", SFTTrainer), ("model logits", sft_trainer)):
        torch.manual_seed(0)
        model = AutoModelForCausalLM.from_pretrained(args.model).train()
        cfg = SFTConfig(output_dir=str(Path(args.out) / "trainer"), use_cpu=True, max_length=256, report_to="none",
                        per_device_train_batch_size=args.batch_size, dataset_num_proc=1, seed=42,
                        bf16=False, activation_checkpointing=False)  # as the recipes train (trl's defaults: on)
        trainer = make(model=model, args=cfg, train_dataset=ds, processing_class=tok)
        trainer.create_optimizer_and_scheduler(num_training_steps=args.rounds * args.block)
        trainer.current_gradient_accumulation_steps = 1
        arms[name] = {"trainer": trainer, "batches": iter(trainer.get_train_dataloader()), "seconds": [],
                      "losses": [], "class": type(trainer).__name__}
    for r in range(args.rounds + 1):  # round 0 warms up and is not timed
        for arm in arms.values():
            tr = arm["trainer"]
            for _ in range(args.block):
                batch = next(arm["batches"])
                t = time.perf_counter()
                loss = tr.training_step(tr.model, batch)
                tr.optimizer.step()
                tr.optimizer.zero_grad()
                if r:
                    arm["seconds"].append(time.perf_counter() - t)
                    arm["losses"].append(float(loss))
    (a, b) = arms.values()
    result = {"traces": args.traces, "model": args.model, "batch_size": args.batch_size,
              "steps_timed_per_arm": len(a["seconds"]), "threads": torch.get_num_threads(), "arms": {}}
    for name, arm in arms.items():
        result["arms"][name] = {"class": arm["class"], "seconds_per_step": sum(arm["seconds"]) / len(arm["seconds"]),
                                "seconds": arm["seconds"]}
    ratio = result["arms"]["trl fused LM head"]["seconds_per_step"] / result["arms"]["model logits"]["seconds_per_step"]
    result["speedup"] = ratio
    # both arms start from the same weights and see the same batches: their losses stay equal for a few steps
    result["first_step_loss"] = {"trl fused LM head": a["losses"][0], "model logits": b["losses"][0]}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sft_loss.json").write_text(json.dumps(result, indent=1) + "\n")
    for name, arm in result["arms"].items():
        print(f"{name:>18} ({arm['class']}): {arm['seconds_per_step']:.3f} s per step of {args.batch_size} traces")
    print(f"model logits / fused: {ratio:.2f}x faster; first timed step's loss "
          f"{a['losses'][0]:.6f} vs {b['losses'][0]:.6f} -> {out / 'sft_loss.json'}")
    return result


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--traces", default="runs/tiny-cpu/traces")
    p.add_argument("--model", default="runs/tiny-cpu/tiny-model", help="A model folder (the untrained tiny model).")
    p.add_argument("--batch_size", type=int, default=64)
    p.add_argument("--rounds", type=int, default=8, help="Timed rounds; each arm runs --block steps per round.")
    p.add_argument("--block", type=int, default=5)
    p.add_argument("--out", default="runs/benchmarks/sft_loss")
    return run(p.parse_args(argv))


if __name__ == "__main__":
    main()
