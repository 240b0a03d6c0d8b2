"""A controlled test: fixed rows through GRPOTrainer's loss, so it can be set beside SFT on the same rows.

Fine-tuning on the agent's own verified answers helps offline (`benchmarks/self_train_rounds.py`) and did not inside
GRPO (docs/method.md §4). This script separates the optimisation from the data. The GRPO stage runs as configured,
except that its prompts are the rows of `--rows` (a traces-format dataset, e.g. a round's `r1_rows`), and its
"generation" returns each row's own completion, tokenized as the SFT stage tokenizes it (the chat template over
prompt + completion, cut after the first end-of-turn token), through trl's `rollout_func` hook. With
`reward_weights: [0, 0]` and `verified_bonus: 1` every completion's advantage is 1 on every token, so GRPO's loss
(one pass, ratio 1, `loss_type: dapo`: a token mean over the batch) is the SFT loss on the batch's rows: the same
rows, rate, steps and letter deal as the offline round should then give the offline round's model.

    python benchmarks/grpo_fixed_rows.py --rows runs/x/rounds1/r1_rows -- \\
        --config recipes/tiny-cpu-paper/grpo.yaml --output_dir runs/x/fixed --reward_weights 0 0 \\
        --verified_bonus 1 --hinted_prompt_share 0 --num_generations 2 --per_device_train_batch_size 128 \\
        --generation_batch_size 128 --learning_rate 2e-4 --lr_scheduler_type cosine --warmup_steps 0 \\
        --weight_decay 0.01 --max_steps 200 --symbol_shuffle true

Its companion, online data from a fixed model (to tell the harm of training on the policy's own, moving samples
from that of sampled data as such), needs no script: the GRPO stage's `--sampler_refresh_steps N` with N >= max_steps
has a frozen copy of the input checkpoint sample every completion (session 23's run RF; docs/method.md §4).

Everything after `--` is the GRPO stage's own arguments (`rulealign grpo --help`). The held-out evaluation is the
stage's own (OUTPUT_DIR/heldout_eval.json, per family).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _ids(enc: Any) -> list[int]:
    """apply_chat_template(tokenize=True) gives a list or a BatchEncoding, by transformers version."""
    if isinstance(enc, dict) or hasattr(enc, "keys"):
        enc = enc["input_ids"]
    return list(enc)


def completion_ids(tok: Any, prompt: list[dict], completion: list[dict], eos_ids: list[int]) -> list[int]:
    """The completion's tokens as SFT trains them: the chat template over prompt + completion after the generation
    prompt, through the first end-of-turn token (what GRPO's generation keeps)."""
    head = _ids(tok.apply_chat_template(prompt, add_generation_prompt=True, tokenize=True))
    full = _ids(tok.apply_chat_template(prompt + completion, tokenize=True))
    if full[: len(head)] != head:
        raise ValueError("the chat template's prompt part differs between prompt alone and prompt + completion")
    rest = full[len(head):]
    cut = next((i for i, t in enumerate(rest) if t in eos_ids), None)
    if cut is None:
        raise ValueError(f"no end-of-turn token {eos_ids} in the templated completion")
    return rest[: cut + 1]


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "--" not in argv:
        raise SystemExit("usage: grpo_fixed_rows.py --rows DIR -- <rulealign grpo arguments>")
    cut = argv.index("--")
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", required=True, help="traces-format dataset (prompt, completion, state columns)")
    args = ap.parse_args(argv[:cut])

    from datasets import load_from_disk
    from trl import GRPOConfig, ModelConfig

    import rulealign.stages.grpo as grpo
    from rulealign.cli import setup_logging
    from rulealign.commands import make_parser

    data = load_from_disk(args.rows)
    data = data["train"] if "train" in data else data
    by_prompt = {r["prompt"][-1]["content"]: r["completion"] for r in data.select_columns(["prompt", "completion"])}
    print(f"grpo_fixed_rows: {len(data)} rows, {len(by_prompt)} distinct prompts", flush=True)

    def fixed_prompts(script_args: Any, model: Any, tok: Any, seed: int) -> tuple[Any, dict]:
        cols = ["prompt", "expert_action", "rule", "unit",
                *(k for k in grpo.PROMPT_KEYS if k != "unit" and k in data.column_names)]
        return data.select_columns(cols), {"pool": len(data), "fixed_rows": args.rows}

    def rollout(prompts: list, trainer: Any) -> dict:
        tok = trainer.processing_class
        prompt_ids, _, _ = trainer._tokenize_prompts(prompts)
        comps = [completion_ids(tok, p, by_prompt[p[-1]["content"]], list(trainer.eos_token_ids)) for p in prompts]
        return {"prompt_ids": [list(p) for p in prompt_ids], "completion_ids": comps, "logprobs": None}

    base_class = grpo.rule_credit_grpo_class

    def with_rollout(*a: Any, **kw: Any) -> type:
        cls = base_class(*a, **kw)

        class FixedRows(cls):
            def __init__(self, *ia: Any, **ikw: Any) -> None:
                super().__init__(*ia, rollout_func=rollout, **ikw)

        return FixedRows

    grpo.build_grpo_prompts = fixed_prompts
    grpo.rule_credit_grpo_class = with_rollout
    setup_logging()
    parser = make_parser((grpo.GRPOScriptArguments, GRPOConfig, ModelConfig))
    script_args, training_args, model_args = parser.parse_args_and_config(argv[cut + 1:])
    if not script_args.verified_bonus:
        raise SystemExit("grpo_fixed_rows: set --verified_bonus (> 0): it is what gives the fixed rows their advantage")
    grpo.run_grpo(script_args, training_args, model_args)


if __name__ == "__main__":
    main()
