"""A ready GPU check of the paper's setting: protocol (i)'s loop at Qwen2.5-1.5B's exact size.

A model with Qwen2.5-1.5B-Instruct's exact architecture (hidden 1536, 28 layers, 12 heads, 2 KV heads,
intermediate 8960, vocab 151,936, tied embeddings) and random weights, in bf16, with the real Qwen2.5 tokenizer
(built offline, rulealign.qwen_tokenizer) and the Qwen recipe's `full` prompts. Every decision is forced to
`--tokens` new tokens (min_new_tokens = max_new_tokens: the measured completion length of the recipe's traces),
and the loop executes the rule teacher's answer in its place (random weights write noise), so the plant follows
what a trained agent would do while each step costs what a trained agent's decision costs. Timed per step in
protocol (i)'s loop (rule validator, no reprompts: a trained agent's first answers are right):

- batch 1: one episode at a time, one decision per generate call (the paper's mode);
- lockstep: 30 and 60 episodes advanced together, one batched generate per step.

Printed side by side: p50 / p95 / p99 / max seconds per step, decisions per second, and the lockstep
throughput against batch 1. Per-step records and the summary are written to `--out`.

Needs only torch, transformers and numpy (plus tiktoken + qwen-tokenizer, or a tokenizer folder saved here by
`python -m rulealign.qwen_tokenizer DIR` and passed as `--tokenizer DIR`): no trl, datasets, gymnasium or hub.

    python -m benchmarks.gpu_check                        # one GPU: about 3-6 minutes on an H100
    python -m benchmarks.gpu_check --tiny --device cpu    # the same code path here, a tiny config (seconds)
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

# Qwen/Qwen2.5-1.5B-Instruct's config.json (the architecture; the weights here are random)
QWEN25_15B = dict(hidden_size=1536, intermediate_size=8960, num_hidden_layers=28, num_attention_heads=12,
                  num_key_value_heads=2, vocab_size=151936, max_position_embeddings=32768, rms_norm_eps=1e-6,
                  tie_word_embeddings=True, hidden_act="silu", use_sliding_window=False, sliding_window=None,
                  max_window_layers=21, rope_parameters={"rope_type": "default", "rope_theta": 1000000.0},
                  bos_token_id=151643, eos_token_id=151645)
# the same code path at a size a CPU runs in seconds (the vocabulary stays the real one)
TINY = dict(QWEN25_15B, hidden_size=64, intermediate_size=128, num_hidden_layers=2, num_attention_heads=4,
            num_key_value_heads=2, max_window_layers=2)
# mean completion tokens of the Qwen recipe's traces under the real tokenizer (benchmarks/qwen_tokens.py)
DEFAULT_TOKENS = 48


def build_model(tiny: bool, device: str, dtype: str):
    import torch
    from transformers import AutoModelForCausalLM, Qwen2Config

    cfg = Qwen2Config(**(TINY if tiny else QWEN25_15B))
    torch.manual_seed(0)
    with torch.device(device):
        model = AutoModelForCausalLM.from_config(cfg, dtype=getattr(torch, dtype))
    model.eval()
    model.generation_config.pad_token_id = 151643
    return model


def load_qwen_tokenizer(path: str | None):
    if path:
        from transformers import PreTrainedTokenizerFast

        return PreTrainedTokenizerFast.from_pretrained(path)
    from rulealign.qwen_tokenizer import build_qwen25_tokenizer

    return build_qwen25_tokenizer()


def forced_agent(model, tok, tokens: int, reasoning_style: str):
    """An ActionAgent whose every decision is `tokens` generated tokens, answered with the rule teacher's trace."""
    from rulealign.agents import ActionAgent, Decision, TransformersBackend
    from rulealign.states import expert_of, state_of
    from rulealign.teachers import RuleTeacher

    teacher = RuleTeacher(reasoning_style)

    class ForcedLengthAgent(ActionAgent):
        def _generate(self, rows, prompts, do_sample, seed):
            gens = self.backend.generate(prompts, do_sample=do_sample, seed=seed)
            return [Decision(teacher.trace(r), expert_of(state_of(r))[0], g.tokens, g.latency_s)
                    for g, r in zip(gens, rows)]

    backend = TransformersBackend(model, tok, max_new_tokens=tokens, min_new_tokens=tokens, batch_size=1024)
    return ForcedLengthAgent(backend, prompt_style="full", decision_cache=False)


def per_step(records: list[dict]) -> np.ndarray:
    """Seconds per loop step: the decision latency of the step (one batched call covers every episode)."""
    by_step: dict[int, float] = {}
    for r in records:
        by_step[r["step"]] = max(by_step.get(r["step"], 0.0), r["latency_s"])
    return np.array([by_step[k] for k in sorted(by_step)])


def run(args) -> dict:
    import torch
    import transformers

    from rulealign.artifacts import write_text_atomic
    from rulealign.loop import LoopConfig, run_closed_loop
    from rulealign.scenarios import sample_scenarios

    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    dtype = args.dtype or ("bfloat16" if device.startswith("cuda") else "float32")
    t0 = time.perf_counter()
    model = build_model(args.tiny, device, dtype)
    tok = load_qwen_tokenizer(args.tokenizer)
    agent = forced_agent(model, tok, args.tokens, args.reasoning_style)
    setup_s = time.perf_counter() - t0
    cfg = LoopConfig(n_max=1, validator="rules")
    n_lock = [int(e) for e in args.episodes.split(",") if e]
    scn = sample_scenarios(max(n_lock + [args.batch1_episodes]), args.steps, seed=7, stream="eval")
    agent.act([{"T": 20.0, "T_low": 18.0, "T_high": 22.0, "T_safe_low": 15.0, "T_safe_high": 25.0, "a_prev": 0,
                "unit": "Q"}])  # warm-up (kernels, allocator)
    modes: dict[str, list[dict]] = {}
    t = time.perf_counter()
    modes["batch 1"] = [r for e in range(args.batch1_episodes)
                        for r in run_closed_loop(scn.subset([e]), agent, cfg, None, progress=False,
                                                 protocol="gpu_check_batch1")]
    walls = {"batch 1": time.perf_counter() - t}
    for n in n_lock:
        t = time.perf_counter()
        modes[f"lockstep {n}"] = run_closed_loop(scn.subset(list(range(n))), agent, cfg, None, progress=False,
                                                 protocol=f"gpu_check_lockstep{n}")
        walls[f"lockstep {n}"] = time.perf_counter() - t
    rows = []
    for name, recs in modes.items():
        s = per_step(recs) if name != "batch 1" else np.array([r["latency_s"] for r in recs])
        rows.append({"mode": name, "episodes": 1 if name == "batch 1" else int(name.split()[1]),
                     "decisions": len(recs), "wall_s": round(walls[name], 3),
                     "decisions_per_s": round(len(recs) / walls[name], 2),
                     "tokens_per_decision": float(np.mean([r["tokens"] for r in recs])),
                     **{f"{q}_s": round(float(np.percentile(s, p)), 4) for q, p in
                        (("p50", 50), ("p95", 95), ("p99", 99), ("max", 100))},
                     "mean_s": round(float(s.mean()), 4)})
    base = rows[0]["decisions_per_s"]
    for r in rows:
        r["throughput_vs_batch1"] = round(r["decisions_per_s"] / base, 2)
    dev_name = torch.cuda.get_device_name(0) if device.startswith("cuda") else (platform.processor() or "cpu")
    summary = {"device": device, "device_name": dev_name, "dtype": dtype, "config": "tiny" if args.tiny else
               "Qwen2.5-1.5B", "parameters": sum(p.numel() for p in model.parameters()),
               "forced_tokens": args.tokens, "steps": args.steps, "setup_s": round(setup_s, 1),
               "torch": torch.__version__, "transformers": transformers.__version__,
               "goal": "batch 1: p50 <= 0.25 s, p99 <= 0.5 s per step (paper: 3.84 s mean)", "modes": rows}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "records.jsonl", "w") as f:
        for name, recs in modes.items():
            for r in recs:
                f.write(json.dumps({"mode": name, "episode": r["episode"], "step": r["step"],
                                    "latency_s": r["latency_s"], "tokens": r["tokens"],
                                    "batch_size": r.get("batch_size")}) + "\n")
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def print_table(summary: dict) -> None:
    print(f"{summary['config']} ({summary['parameters'] / 1e6:.1f} M parameters, {summary['dtype']}) on "
          f"{summary['device']} ({summary['device_name']}); {summary['forced_tokens']} tokens per decision, "
          f"{summary['steps']} steps; torch {summary['torch']}, transformers {summary['transformers']}")
    print(f"{'mode':<14} {'p50 s':>8} {'p95 s':>8} {'p99 s':>8} {'max s':>8} {'decisions/s':>12} {'vs batch 1':>11}")
    for r in summary["modes"]:
        print(f"{r['mode']:<14} {r['p50_s']:>8.3f} {r['p95_s']:>8.3f} {r['p99_s']:>8.3f} {r['max_s']:>8.3f} "
              f"{r['decisions_per_s']:>12.1f} {r['throughput_vs_batch1']:>10.1f}x")
    print(f"goal: {summary['goal']}")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tiny", action="store_true", help="a tiny config over the real vocabulary (CPU check)")
    ap.add_argument("--device", default=None, help="cuda | cuda:N | cpu (default: cuda when available)")
    ap.add_argument("--dtype", default=None, help="bfloat16 | float16 | float32 (default: bf16 on GPU)")
    ap.add_argument("--tokenizer", default=None, help="a saved Qwen2.5 tokenizer folder (default: build it "
                                                      "from the qwen-tokenizer package)")
    ap.add_argument("--tokens", type=int, default=DEFAULT_TOKENS, help="tokens generated per decision")
    ap.add_argument("--reasoning_style", default="words", help="the rule teacher's style of the executed traces")
    ap.add_argument("--steps", type=int, default=40, help="loop steps per episode")
    ap.add_argument("--batch1_episodes", type=int, default=2, help="episodes run one at a time at batch 1")
    ap.add_argument("--episodes", default="30,60", help="comma list: episodes advanced in lockstep")
    ap.add_argument("--out", default="runs/gpu_check", help="folder for records.jsonl and summary.json")
    args = ap.parse_args(argv)
    for name in ("tokens", "steps", "batch1_episodes"):
        if getattr(args, name) < 1:
            ap.error(f"--{name}={getattr(args, name)}; allowed: an integer >= 1")
    if args.dtype not in (None, "bfloat16", "float16", "float32"):
        ap.error(f"--dtype={args.dtype!r}; allowed: bfloat16, float16, float32")
    try:
        eps = [int(e) for e in args.episodes.split(",") if e]
    except ValueError:
        eps = []
    if not eps or min(eps) < 1:
        ap.error(f"--episodes={args.episodes!r}; allowed: a comma list of integers >= 1, e.g. 30,60")
    summary = run(args)
    print_table(summary)
    return summary


if __name__ == "__main__":
    main()
