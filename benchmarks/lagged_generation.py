"""The lagged GRPO sampler's generation (`training.LaggedSampler._generate`) against plain `generate`.

A round of `sampler_refresh_steps` starts by writing every prompt's group: the snapshot's greedy answer and its
samples. The sampler writes them with the agents' in-place KV cache (`kvcache.growing_cache`) and the greedy answers
with `decoding.greedy_generate` (finished rows dropped from the batch); plain `generate` with transformers' default
cache is the reference. Times both on the same prompts of a states dataset (the recipe's chat template and
left padding), interleaved batch by batch in `--rounds` rounds after an untimed one, checks that the greedy answers
are the same tokens, and prints seconds per batch and the ratios. Saves `<out>/lagged_generation.json`.

    python benchmarks/lagged_generation.py --model runs/tiny-cpu-paper/sft --states runs/tiny-cpu-paper/states
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="runs/tiny-cpu-paper/sft")
    ap.add_argument("--states", default="runs/tiny-cpu-paper/states")
    ap.add_argument("--batch", type=int, default=128, help="prompts a generate call (a step's new prompts)")
    ap.add_argument("--batches", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2, help="timed rounds (one more untimed)")
    ap.add_argument("--temperature", type=float, default=0.5)
    ap.add_argument("--max_new_tokens", type=int, default=128)
    ap.add_argument("--out", default="runs/bench/lagged_generation")
    args = ap.parse_args(argv)
    for p in (args.model, args.states):
        if not Path(p).exists():
            raise SystemExit(f"{p} does not exist: run `rulealign run recipes/tiny-cpu-paper --only states traces sft` "
                             "first, or pass --model/--states")
    import torch
    from datasets import load_from_disk
    from transformers import GenerationConfig

    from rulealign.agents import TransformersBackend
    from rulealign.decoding import through_first_end
    from rulealign.models import load_for_inference
    from rulealign.training import LaggedSampler

    model, tok = load_for_inference(args.model, "cpu", dtype="float32")
    rows = load_from_disk(args.states)["train"].select(range(args.batch * args.batches))
    eos = TransformersBackend(model, tok).eos_ids  # the agents' end tokens (<|im_end|>, the tokenizer's eos)
    prompts = [list(tok.apply_chat_template(r["prompt"], add_generation_prompt=True, tokenize=True,
                                            return_dict=True)["input_ids"]) for r in rows]
    config = GenerationConfig(max_new_tokens=args.max_new_tokens, do_sample=True, temperature=args.temperature,
                              pad_token_id=tok.pad_token_id, eos_token_id=eos, top_k=None, top_p=1.0)
    trainer = SimpleNamespace(processing_class=tok, generation_config=config, eos_token_ids=eos)
    sampler = LaggedSampler(model, refresh_steps=1)

    def plain(batch: list[list[int]], greedy: bool) -> list[list[int]]:
        from trl.trainer.utils import pad

        ids = pad([torch.tensor(p) for p in batch], padding_value=tok.pad_token_id, padding_side="left")
        mask = pad([torch.ones(len(p), dtype=torch.long) for p in batch], padding_value=0, padding_side="left")
        kw = {"do_sample": False, "temperature": None, "top_p": None, "top_k": None} if greedy else {}
        with torch.no_grad():
            out = sampler.snapshot.generate(input_ids=ids, attention_mask=mask, generation_config=config, **kw)
        return through_first_end(out[:, ids.size(1):].tolist(), eos)

    arms = {"generate": plain, "LaggedSampler": lambda b, g: sampler._generate(b, trainer, g)}
    seconds = {(a, g): [] for a in arms for g in (True, False)}
    same = True
    for r in range(args.rounds + 1):
        for i in range(args.batches):
            batch = prompts[i * args.batch:(i + 1) * args.batch]
            for greedy in (True, False):
                got = {}
                for name, fn in arms.items():
                    t0 = time.perf_counter()
                    got[name] = fn(batch, greedy)
                    if r:
                        seconds[(name, greedy)].append(time.perf_counter() - t0)
                if greedy:
                    same &= got["generate"] == got["LaggedSampler"]
    mean = {k: sum(v) / len(v) for k, v in seconds.items()}
    result = {"model": args.model, "batch": args.batch, "batches": args.batches, "rounds": args.rounds,
              "seconds_per_batch": {f"{a} {'greedy' if g else 'sampled'}": round(s, 3) for (a, g), s in mean.items()},
              "speedup_greedy": round(mean[("generate", True)] / mean[("LaggedSampler", True)], 3),
              "speedup_sampled": round(mean[("generate", False)] / mean[("LaggedSampler", False)], 3),
              "greedy_answers_identical": same}
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "lagged_generation.json").write_text(json.dumps(result, indent=2))
    for mode, g in (("greedy", True), ("sampled", False)):
        print(f"{mode:>8}: generate {mean[('generate', g)]:.2f} s a batch of {args.batch}, LaggedSampler "
              f"{mean[('LaggedSampler', g)]:.2f} s: {mean[('generate', g)] / mean[('LaggedSampler', g)]:.2f}x")
    print(f"greedy answers identical: {same} -> {Path(args.out) / 'lagged_generation.json'}")


if __name__ == "__main__":
    main()
