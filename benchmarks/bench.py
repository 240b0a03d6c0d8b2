"""Throughput benchmarks, printed side by side in one run.

    python -m benchmarks.bench [--only states,...]

- states: generating + labelling 1,000,000 states (no prompts); rendering prompts for 100,000.
- lockstep: the protocol (i) loop with all 30 episodes advanced together vs one episode at a time.
- latency: per-decision latency (p50/p95/p99) of the tiny model at batch 1.
- decision_cache: the protocol (i) loop with and without the greedy decision cache (same actions).
- kv_cache: batched generate with transformers' DynamicCache (a torch.cat per token and layer) against
  rulealign.kvcache.GrowingCache (written in place), batch 1 / 30 / 512, greedy and sampled; same completions.
- drop_finished: greedy decisions with transformers' `generate` (every row decoded until the batch's longest ends)
  against rulealign.decoding.greedy_generate (answered rows leave the batch), 512 and 2,000 prompts (the seven
  generalization families) at batch 512; same completions.
- loss_buckets: GRPO's loss (forward + backward) on 128 verified answers in one padded batch against four parts
  by completion length (`loss_buckets: 4`); same gradient.
- per_step: the Python work of one loop step for one state, the general (array) code against the one-state paths
  the loop takes since session 23 (a step record without dataclasses.asdict's per-leaf deepcopy, the rules and the
  rounding to tenths without numpy's array machinery); same results; then protocol (i) with the rule controller
  (HRBC) in one lockstep pool, where this work is all there is.
- traces: the rule teacher's traces of 20,000 greenhouse states, each state labelled and its comparisons checked
  through the vectorized engine (one-element arrays, before session 37) against the one-state paths; then the
  traces stage's rows, `select(...).add_column` against built in Arrow (`stages.traces._with_columns`); same output.
The model sections need a trained checkpoint (default runs/tiny-cpu/grpo; `make demo` makes it).
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def timed(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_states() -> list[tuple[str, float, str]]:
    from rulealign.states import sample_states, states_to_columns

    arr = sample_states(100_000, 0)
    rows = [
        ("generate+label 1,000,000 states", timed(lambda: sample_states(1_000_000, 7)), "target < 5 s"),
        ("render 100,000 compact prompts",
         timed(lambda: states_to_columns(arr, ["Q"], "compact", 0)), "target < 10 s"),
        ("render 100,000 full prompts", timed(lambda: states_to_columns(arr, ["Q"], "full", 0)), "target < 10 s"),
    ]
    return rows


def _agent(model: str):
    from rulealign.agents import ActionAgent, TransformersBackend

    return ActionAgent(TransformersBackend.from_path(model, "cpu", batch_size=512))


def bench_lockstep(model: str = "runs/tiny-cpu/grpo", episodes: int = 30, steps: int = 40):
    """Protocol (i) loop: all episodes in lockstep vs the same episodes one after another (same model)."""
    from rulealign.loop import LoopConfig, run_closed_loop
    from rulealign.reprompting import TeacherRepromptAgent
    from rulealign.scenarios import sample_scenarios
    from rulealign.teachers import RuleTeacher

    agent = _agent(model)
    scn = sample_scenarios(episodes, steps, seed=7, stream="eval")
    rp = TeacherRepromptAgent(RuleTeacher())
    t = time.perf_counter()
    run_closed_loop(scn, agent, LoopConfig(), rp, progress=False)
    lock = time.perf_counter() - t
    t = time.perf_counter()
    for e in range(episodes):
        run_closed_loop(scn.subset([e]), agent, LoopConfig(), rp, progress=False)
    seq = time.perf_counter() - t
    # What batching alone buys with this model on this machine: one batched generate of `episodes`
    # prompts against `episodes` generates of one prompt (no loop, no plant, no reprompts).
    recs = run_closed_loop(scn.subset(list(range(episodes))), agent, LoopConfig(n_max=1), None, progress=False,
                           protocol="probe")[:episodes]
    rows = [{k: r[k] for k in ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "unit")} for r in recs]
    g1 = timed(lambda: [agent.act([r]) for r in rows], repeat=2)
    gb = timed(lambda: agent.act(rows), repeat=2)
    n_att = sum(len(r["attempts"]) for r in recs) / max(len(recs), 1)
    return [(f"lockstep: {episodes} episodes x {steps} steps", lock, f"{model}"),
            (f"sequential: same {episodes} episodes one by one", seq, f"ratio {seq / lock:.1f}x (target >= 10x)"),
            (f"generate {episodes} prompts one at a time", g1, f"{1000 * g1 / episodes:.1f} ms per prompt"),
            (f"generate {episodes} prompts as one batch", gb,
             f"batching alone gives {g1 / gb:.1f}x on these states ({n_att:.2f} attempts/step)")]


def bench_latency(model: str = "runs/tiny-cpu/grpo", n: int = 200):
    """Per-decision latency at batch 1 (what one controller sees), greedy, p50/p95/p99."""
    from rulealign.states import sample_states, states_to_columns

    agent = _agent(model)
    arr = sample_states(n, 0, "benchmark")
    cols = states_to_columns(arr, ["Q"], "compact", 0)
    keys = ("T", "T_low", "T_high", "T_safe_low", "T_safe_high", "a_prev", "unit")
    rows = [{k: cols[k][i] for k in keys} for i in range(n)]
    lat, toks = [], []
    for r in rows:
        t = time.perf_counter()
        d = agent.act([r])[0]
        lat.append(time.perf_counter() - t)
        toks.append(d.tokens)
    lat = np.array(lat) * 1000
    p50, p95, p99 = np.percentile(lat, [50, 95, 99])
    return [(f"latency per decision, batch 1 ({n} states)", float(np.mean(lat)) / 1000,
             f"p50 {p50:.1f} ms, p95 {p95:.1f} ms, p99 {p99:.1f} ms, {np.mean(toks):.1f} tokens")]


def bench_decision_cache(model: str = "runs/tiny-cpu/grpo", episodes: int = 30, steps: int = 100):
    """Protocol (i) loop (greedy, rule validator, no reprompts) with and without the decision cache."""
    from rulealign.agents import ActionAgent, TransformersBackend
    from rulealign.loop import LoopConfig, run_closed_loop
    from rulealign.scenarios import sample_scenarios

    scn = sample_scenarios(episodes, steps, seed=7, stream="eval")
    res = {}
    for cache in (False, True):
        agent = ActionAgent(TransformersBackend.from_path(model, "cpu", batch_size=512), decision_cache=cache)
        t = time.perf_counter()
        recs = run_closed_loop(scn, agent, LoopConfig(n_max=1), None, progress=False)
        res[cache] = (time.perf_counter() - t, [r["executed_action"] for r in recs],
                      float(np.mean([r["cached"] for r in recs])))
    same = sum(a == b for a, b in zip(res[False][1], res[True][1]))
    return [(f"loop {episodes} x {steps}, no decision cache", res[False][0], ""),
            (f"loop {episodes} x {steps}, decision cache", res[True][0],
             f"{res[False][0] / res[True][0]:.2f}x faster; {100 * res[True][2]:.1f} % of steps cached; same actions "
             f"{same}/{len(res[True][1])}")]


def bench_kv_cache(model: str = "runs/tiny-cpu/grpo"):
    """Batched generate, DynamicCache vs GrowingCache (rulealign/kvcache.py): seconds per call, same completions."""
    from rulealign.agents import ActionAgent, TransformersBackend
    from rulealign.data import load_eval_set

    rows = load_eval_set("generalization/unseen_units")[:512]
    out = []
    agents = {g: ActionAgent(TransformersBackend.from_path(model, "cpu", batch_size=512, growing_cache=g,
                                                           drop_finished=False))
              for g in (False, True)}
    for n, sample in ((1, False), (30, False), (512, False), (512, True)):
        secs, comp = {}, {}
        for g, agent in agents.items():
            agent.act(rows[:2])
            t = time.perf_counter()
            reps = 20 if n == 1 else 1
            for k in range(reps):
                dec = agent.act(rows[k: k + n] if n == 1 else rows[:n], do_sample=sample, seed=3)
            secs[g] = (time.perf_counter() - t) / reps
            comp[g] = [d.completion for d in dec]
        mode = "sampled" if sample else "greedy"
        out.append((f"generate {n} prompts, {mode}, DynamicCache", secs[False], ""))
        out.append((f"generate {n} prompts, {mode}, GrowingCache", secs[True],
                    f"{secs[False] / secs[True]:.2f}x faster; same completions: {comp[False] == comp[True]}"))
    return out


def bench_drop_finished(model: str = "runs/tiny-cpu/grpo"):
    """Greedy batched decisions: `generate` against `greedy_generate` (finished rows dropped); same completions."""
    from rulealign.agents import ActionAgent, TransformersBackend
    from rulealign.data import load_eval_set
    from rulealign.states import FAMILIES

    rows = [r for f in FAMILIES for r in load_eval_set(f"generalization/{f}")[:286]][:2000]
    backend = TransformersBackend.from_path(model, "cpu", batch_size=512)
    agent = ActionAgent(backend)
    agent.act(rows[:8])
    out = []
    for n in (512, 2000):
        secs, comp = {}, {}
        for drop in (False, True, False, True):  # interleaved, best of two: the host's speed drifts
            backend.drop_finished = drop
            t = time.perf_counter()
            dec = agent.act(rows[:n], do_sample=False)
            secs[drop] = min(secs.get(drop, float("inf")), time.perf_counter() - t)
            comp[drop] = [(d.completion, d.tokens) for d in dec]
        tokens = np.mean([t for _, t in comp[False]])
        out.append((f"greedy {n} prompts, generate", secs[False], f"{tokens:.1f} tokens a decision"))
        out.append((f"greedy {n} prompts, finished rows dropped", secs[True],
                    f"{secs[False] / secs[True]:.2f}x faster; same completions: {comp[False] == comp[True]}"))
    return out


def bench_loss_buckets(model: str = "runs/tiny-cpu/grpo", n: int = 128, buckets: int = 4):
    """GRPO's loss (forward + backward) on a batch of verified answers as `merge_identical` leaves it (the rules'
    traces of `n` held-out family states, half of them merged pairs of advantage 2), in one padded batch against
    `loss_buckets` parts by completion length (`rulealign.grpo.rows.length_buckets`); same gradient."""
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from rulealign.data import load_eval_set
    from rulealign.grpo.rows import length_buckets
    from rulealign.states import FAMILIES
    from rulealign.teachers import RuleTeacher

    rows = [r for f in FAMILIES for r in load_eval_set(f"generalization/{f}")[:64]]
    rows = [rows[i] for i in np.random.default_rng(0).permutation(len(rows))[:n]]
    tok = AutoTokenizer.from_pretrained(model)
    net = AutoModelForCausalLM.from_pretrained(model, dtype=torch.float32)
    prompts = _agent(model).prompts(rows)
    teacher = RuleTeacher("digits")
    pids = [list(tok.apply_chat_template(p, add_generation_prompt=True, tokenize=True, return_dict=True)["input_ids"])
            for p in prompts]
    cids = [tok.encode(teacher.trace(r), add_special_tokens=False) + [tok.eos_token_id] for r in rows]
    P, C = max(map(len, pids)), max(map(len, cids))
    pad = tok.pad_token_id
    batch = {"prompt_ids": torch.tensor([[pad] * (P - len(p)) + p for p in pids]),
             "prompt_mask": torch.tensor([[0] * (P - len(p)) + [1] * len(p) for p in pids]),
             "completion_ids": torch.tensor([c + [pad] * (C - len(c)) for c in cids]),
             "completion_mask": torch.tensor([[1] * len(c) + [0] * (C - len(c)) for c in cids]),
             "advantages": torch.tensor([2.0 if i % 2 else 1.0 for i in range(n)])}
    total = batch["completion_mask"].sum()

    def loss_of(b):
        ids = torch.cat([b["prompt_ids"], b["completion_ids"]], dim=1)
        mask = torch.cat([b["prompt_mask"], b["completion_mask"]], dim=1)
        w = b["completion_ids"].size(1)
        logits = net(input_ids=ids, attention_mask=mask).logits[:, -w - 1:-1]
        logp = logits.log_softmax(-1).gather(-1, b["completion_ids"][..., None]).squeeze(-1)
        return -(logp * b["advantages"][:, None] * b["completion_mask"]).sum() / total

    def grad(parts):
        net.zero_grad()
        sum(loss_of(p) for p in parts).backward()
        return torch.cat([p.grad.reshape(-1) for p in net.parameters() if p.grad is not None])

    parts = length_buckets(batch, buckets)
    cells = [p["completion_ids"].size(0) * (p["prompt_ids"].size(1) + p["completion_ids"].size(1))
             for p in (batch, *parts)]
    secs: dict[int, float] = {}
    for k, split in ((1, [batch]), (buckets, parts), (1, [batch]), (buckets, parts)):  # interleaved: drift
        t = time.perf_counter()
        g = grad(split)
        secs[k] = min(secs.get(k, float("inf")), time.perf_counter() - t)
        if k == 1:
            g_one = g
        else:
            g_parts = g
    diff = float((g_one - g_parts).abs().max() / g_one.abs().max())
    return [(f"GRPO loss, {n} rows in one batch", secs[1], f"{cells[0]:,} cells"),
            (f"GRPO loss, {n} rows in {buckets} length buckets", secs[buckets],
             f"{secs[1] / secs[buckets]:.2f}x faster; {sum(cells[1:]):,} cells; gradients differ by {diff:.1e} "
             "of their largest entry")]


def bench_per_step() -> list[tuple[str, float, str]]:
    from dataclasses import asdict

    from rulealign.records import StepRecord, step_record
    from rulealign.rules import expert_rule_index_tenths
    from rulealign.spec import to_tenths

    state = {"T": 12.3, "T_low": 10.0, "T_high": 14.0, "T_safe_low": 7.0, "T_safe_high": 17.0, "T_set": 12.0,
             "T_out": 3.0, "a_prev": 1, "unit": "Q"}
    res = {"attempts": [{"completion": "x" * 60, "agent_action": 1, "hint": None, "valid": True, "tokens": 40}],
           "outcome": "pass", "latency_s": 0.1, "tokens": 40, "leaked_hints": 0}
    n = 20_000
    rec = step_record("closed_loop", "paper", 1, 2, state, 1, "default", res, 1, T_next=12.4, in_range=True)
    same = asdict(StepRecord(**rec)) == rec
    t_new = timed(lambda: [step_record("closed_loop", "paper", 1, 2, state, 1, "default", res, 1) for _ in range(n)])
    t_old = timed(lambda: [asdict(StepRecord(**rec)) for _ in range(n)])
    one = (123, 100, 140, 70, 170, 1)
    arrays = tuple(np.array([v]) for v in one)
    same_rule = int(expert_rule_index_tenths(*one)) == int(expert_rule_index_tenths(*arrays)[0])
    r_new = timed(lambda: [expert_rule_index_tenths(*one) for _ in range(n)])
    r_old = timed(lambda: [expert_rule_index_tenths(*arrays) for _ in range(n)])
    x, xa = 12.35, np.array([12.35])
    t10_new = timed(lambda: [to_tenths(x) for _ in range(n)])
    t10_old = timed(lambda: [to_tenths(xa) for _ in range(n)])
    out = [(f"{n:,} step records, dataclasses.asdict", t_old, ""),
           (f"{n:,} step records, records.step_record", t_new, f"{t_old / t_new:.1f}x faster; same record: {same}"),
           (f"{n:,} rule decisions, array path", r_old, ""),
           (f"{n:,} rule decisions, one-state path", r_new, f"{r_old / r_new:.1f}x faster; same rule: {same_rule}"),
           (f"{n:,} roundings to tenths, array path", t10_old, ""),
           (f"{n:,} roundings to tenths, one-value path", t10_new,
            f"{t10_old / t10_new:.1f}x faster; same: {int(to_tenths(x)) == int(to_tenths(xa)[0])}")]
    from rulealign.loop import LoopConfig, RuleActionAgent, run_closed_loop
    from rulealign.scenarios import sample_scenarios

    scn = sample_scenarios(30, 500, seed=7, stream="eval")
    t0 = time.perf_counter()
    run_closed_loop(scn, RuleActionAgent(), LoopConfig(), None, progress=False)
    out.append(("protocol (i), HRBC, 30 episodes x 500 steps", time.perf_counter() - t0, "in lockstep"))
    return out


def _greenhouse_traces(n: int):
    from rulealign.ruletable import sample, table_named
    from rulealign.ruletable.rows import state_keys
    from rulealign.table_states import columns

    table = table_named("greenhouse")
    cols = columns(table, sample.sample_states(table, n, np.random.default_rng(0), near_fraction=0.6), None,
                   "compact")
    keys = (*state_keys(table), "expert_action", "rule", "prompt")
    return table, [{k: cols[k][i] for k in keys if k in cols} for i in range(n)]


def bench_traces() -> list[tuple[str, float, str]]:
    from unittest import mock

    from datasets import Dataset

    from rulealign.ruletable import engine
    from rulealign.stages.traces import _with_columns
    from rulealign.teachers import RuleTeacher

    table, rows = _greenhouse_traces(20_000)
    teacher = RuleTeacher(table=table)

    def vector_label(t, state):
        a, idx = engine.label(t, {k: np.asarray([v]) for k, v in state.items()})
        return int(a[0]), int(idx[0])

    def old():
        with mock.patch("rulealign.ruletable.text.label_scalar", vector_label), \
                mock.patch("rulealign.ruletable.text.holds_scalar",
                           lambda t, node, st: bool(np.asarray(engine.condition_holds(t, node, st)))):
            return teacher.traces(rows, 7)

    t_old, t_new = timed(old, 1), timed(lambda: teacher.traces(rows, 7), 1)
    same = old() == teacher.traces(rows, 7)
    ds = Dataset.from_list(rows)
    idx = np.random.default_rng(1).permutation(len(ds))[:15_000]
    cols = {"completion": [[{"role": "assistant", "content": f"c{i}"}] for i in idx], "hinted": [False] * len(idx)}

    def old_rows():
        out = ds.select(idx.tolist())
        for k, v in cols.items():
            out = out.add_column(k, v)
        return out

    d_old, d_new = timed(old_rows, 1), timed(lambda: _with_columns(ds, idx, cols), 1)
    same_rows = old_rows().data.table.equals(_with_columns(ds, idx, cols).data.table)
    return [("20,000 greenhouse traces, vectorized engine", t_old, ""),
            ("20,000 greenhouse traces, one-state paths", t_new, f"{t_old / t_new:.1f}x faster; same traces: {same}"),
            ("15,000 trace rows, select + add_column", d_old, ""),
            ("15,000 trace rows, built in Arrow", d_new, f"{d_old / d_new:.1f}x faster; same rows: {same_rows}")]


SECTIONS = {"states": bench_states, "lockstep": bench_lockstep, "latency": bench_latency,
            "decision_cache": bench_decision_cache,
            "kv_cache": bench_kv_cache, "drop_finished": bench_drop_finished, "per_step": bench_per_step,
            "traces": bench_traces, "loss_buckets": bench_loss_buckets}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"comma list of {list(SECTIONS)}")
    ap.add_argument("--model", default="runs/tiny-cpu/grpo", help="checkpoint for the model sections")
    ap.add_argument("--episodes", type=int, default=30, help="lockstep: episodes advanced together")
    ap.add_argument("--steps", type=int, default=40, help="lockstep: steps per episode")
    args = ap.parse_args()
    import os

    print(f"machine: {platform.machine()} {platform.processor() or ''} cores={os.cpu_count()} "
          f"python={platform.python_version()} numpy={np.__version__}")
    print(f"{'benchmark':<48} {'seconds':>10}  note")
    for name in args.only.split(","):
        fn = SECTIONS[name]
        if name in ("states", "per_step", "traces"):
            rows = fn()
        elif name == "lockstep":
            rows = fn(args.model, args.episodes, args.steps)
        else:
            rows = fn(args.model)
        for label, secs, note in rows:
            print(f"{label:<48} {secs:>10.3f}  {note}")


if __name__ == "__main__":
    main()
