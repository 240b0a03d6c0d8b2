import json

import pytest
import torch
import transformers
from transformers import AutoModelForCausalLM
from trl import ModelConfig, SFTConfig

from rulealign.cli import main
from rulealign.grpo import RuleGRPOConfig
from rulealign.models import TinyModelConfig, build_tiny_model
from rulealign.rewards import CASES
from rulealign.stages.grpo import GRPOScriptArguments, run_grpo
from rulealign.stages.sft import ActionScriptArguments, run_sft


@pytest.fixture(scope="module")
def sft_model(tmp_path_factory):
    d = tmp_path_factory.mktemp("g")
    tiny = d / "tiny"
    build_tiny_model(TinyModelConfig(out=str(tiny), hidden_size=64, num_hidden_layers=2, num_attention_heads=4,
                                     num_key_value_heads=4, intermediate_size=256, corpus_states=500))
    main(["states", "--n", "8000", "--n_test", "16", "--seed", "2", "--out", str(d / "states")])
    main(["traces", "--states", str(d / "states"), "--out", str(d / "traces"), "--n", "8000"])
    args = SFTConfig(output_dir=str(d / "sft"), use_cpu=True, bf16=False, activation_checkpointing=False,
                     max_steps=250, per_device_train_batch_size=32, learning_rate=3e-3, warmup_steps=10,
                     logging_steps=20, report_to="none", save_strategy="no", max_length=256, disable_tqdm=True)
    run_sft(ActionScriptArguments(train_data=str(d / "traces"), eval_states=str(d / "states"), eval_n=0), args,
            ModelConfig(model_name_or_path=str(tiny), dtype="float32"))
    return d


def grpo_args(out, **kw):
    base = dict(output_dir=str(out), use_cpu=True, bf16=False, activation_checkpointing=False, num_generations=8,
                per_device_train_batch_size=16, max_completion_length=96, temperature=1.2, learning_rate=1e-3,
                beta=0.0, max_steps=2, logging_steps=1, report_to="none", save_strategy="no", disable_tqdm=True)
    base.update(kw)
    return RuleGRPOConfig(**base)


def test_two_grpo_steps_change_parameters_and_log_case_shares(sft_model):
    d = sft_model
    before = {k: v.clone() for k, v in AutoModelForCausalLM.from_pretrained(d / "sft").state_dict().items()}
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=16,
                                 prompt_pool=64, pass_rate_samples=2, min_prompts=32,
                                 reward_table={"latch_early_exit": -0.6})
    run_grpo(script, grpo_args(d / "grpo"), ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    after = AutoModelForCausalLM.from_pretrained(d / "grpo").state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    m = json.loads((d / "grpo" / "manifest.json").read_text())
    logs = [h for h in m["log_history"] if "cases/correct" in h]
    assert len(logs) == 2
    for h in logs:
        assert sum(h[f"cases/{c}"] for c in CASES) == pytest.approx(1.0)
        assert "rewards/action_reward/mean" in h and "rewards/format_reward/mean" in h
        assert any(k.startswith("rule_acc/") for k in h)
    ev = json.loads((d / "grpo" / "heldout_eval.json").read_text())
    assert {"accuracy_before", "error_rate_before", "error_rate_after", "relative_error_reduction"} <= set(ev)
    assert m["prompts"]["pool"] == 64 and m["prompts"]["kept"] >= 32


def test_grpo_resumes_from_checkpoint(sft_model, caplog):
    d = sft_model
    out = d / "grpo_resume"
    model = ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32")
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=64)
    run_grpo(script, grpo_args(out, max_steps=2, save_strategy="steps", save_steps=2), model)
    assert (out / "checkpoint-2").is_dir()
    # the checkpoint records the seconds its steps took, so a resumed stage counts them in its train_seconds
    clock = json.loads((out / "checkpoint-2" / "train_seconds.json").read_text())
    first = json.loads((out / "manifest.json").read_text())["train_seconds"]
    assert clock["global_step"] == 2 and 0 < clock["train_seconds"] <= first + 0.1
    (out / "checkpoint-2" / "train_seconds.json").write_text(json.dumps({"train_seconds": 1000.0}))  # a long run
    (out / "manifest.json").unlink()  # as if the run had been killed after its checkpoint
    import logging
    caplog.set_level(logging.INFO)
    run_grpo(script, grpo_args(out, max_steps=3, save_strategy="steps", save_steps=2), model)
    assert "resuming from" in caplog.text and "checkpoint-2" in caplog.text
    m = json.loads((out / "manifest.json").read_text())
    assert m["global_step"] == 3
    assert 1000.0 < m["train_seconds"] < 1000.0 + 10 * first  # the resumed-from steps' seconds + this run's step


def test_grpo_wandb_offline(sft_model, monkeypatch, tmp_path):
    d = sft_model
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=32)
    run_grpo(script, grpo_args(tmp_path / "out", max_steps=1, report_to="wandb", run_name="t"),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert runs and any(p.suffix == ".wandb" for p in runs[0].iterdir())


def test_verified_bonus_adds_the_bonus_to_the_rules_own_traces(sft_model, monkeypatch):
    import rulealign.grpo.trainer as training

    calls, real_credit = [], training.verified_advantages
    monkeypatch.setattr(training, "verified_advantages", lambda a, n, div, bonus: calls.append(
        (a.clone(), div, bonus, real_credit(a, n, div, bonus))) or calls[-1][-1])
    d = sft_model
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=32)
    # a generation batch of 32 cut into two steps of 16: trl trims each step's padding columns, the (B, T)
    # advantages with them
    run_grpo(script, grpo_args(d / "grpo_bonus", verified_bonus=0.7, max_steps=2, generation_batch_size=32),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    assert len(calls) == 1  # one generation for the two steps
    adv, div, bonus, out = calls[0]
    assert adv.shape[0] == len(div) == 32
    assert bonus == 0.7
    for a, j, row in zip(adv, div, out):
        assert torch.allclose(row, torch.full_like(row, float(a) + (0.7 if j is None else 0.0)))


def test_lagged_sampler_samples_from_a_snapshot_refreshed_every_k_steps(sft_model, monkeypatch):
    import rulealign.grpo.trainer as training

    seen, real_call = [], training.LaggedSampler.__call__

    def spy(self, prompts, trainer):
        out = real_call(self, prompts, trainer)
        policy = trainer.accelerator.unwrap_model(trainer.model).state_dict()
        same = all(torch.equal(v, policy[k]) for k, v in self.snapshot.state_dict().items())
        eos = set(trainer.eos_token_ids)
        assert len(out["completion_ids"]) == len(out["prompt_ids"]) == len(prompts)
        assert all(c and (c[-1] in eos or len(c) == trainer.max_completion_length) for c in out["completion_ids"])
        seen.append((trainer.state.global_step, self.refreshed_at, same))
        return out

    monkeypatch.setattr(training.LaggedSampler, "__call__", spy)
    d = sft_model
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=32)
    run_grpo(script, grpo_args(d / "grpo_lagged", sampler_refresh_steps=2, max_steps=4),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    # step 0: the input checkpoint; step 1: the policy has moved, the sampler has not; step 2: refreshed
    assert seen == [(0, 0, True), (1, 0, False), (2, 2, True), (3, 2, False)]


def test_lagged_sampler_writes_greedy_answers_and_seeded_samples_as_plain_generate_does(sft_model):
    from types import SimpleNamespace

    from datasets import load_from_disk
    from transformers import AutoTokenizer, GenerationConfig
    from trl.trainer.utils import pad

    from rulealign.grpo.sampler import LaggedSampler

    d = sft_model
    model = AutoModelForCausalLM.from_pretrained(d / "sft").eval()
    tok = AutoTokenizer.from_pretrained(d / "sft")
    rows = load_from_disk(str(d / "states"))["train"].select(range(12))
    prompts = [list(tok.apply_chat_template(r["prompt"], add_generation_prompt=True, tokenize=True, return_dict=True)
                    ["input_ids"]) for r in rows]
    prompts[3] = prompts[3][:-7]  # rows of unequal length: left padding in the batch
    eos = sorted({tok.convert_tokens_to_ids("<|im_end|>"), tok.eos_token_id} - {None})
    config = GenerationConfig(max_new_tokens=40, do_sample=True, temperature=1.5, top_k=None, top_p=1.0,
                              pad_token_id=tok.pad_token_id, eos_token_id=eos)
    trainer = SimpleNamespace(processing_class=tok, generation_config=config, eos_token_ids=eos)
    sampler = LaggedSampler(model, refresh_steps=1)
    ids = pad([torch.tensor(p) for p in prompts], padding_value=tok.pad_token_id, padding_side="left")
    mask = pad([torch.ones(len(p), dtype=torch.long) for p in prompts], padding_value=0, padding_side="left")

    def reference(**kw):
        with torch.no_grad():
            out = model.generate(input_ids=ids, attention_mask=mask, generation_config=config, **kw)
        cut = [next((i for i, t in enumerate(r) if t in eos), None) for r in out[:, ids.size(1):].tolist()]
        return [r if c is None else r[:c + 1] for r, c in zip(out[:, ids.size(1):].tolist(), cut)]

    greedy = reference(do_sample=False, temperature=None, top_p=None, top_k=None)
    assert sampler._generate(prompts, trainer, True) == greedy
    assert any(g[-1] in eos and len(g) < 40 for g in greedy)  # rows that end early leave the batch
    torch.manual_seed(7)
    sampled = reference()
    torch.manual_seed(7)
    assert sampler._generate(prompts, trainer, False) == sampled
    assert sampled != greedy  # temperature 1.5: the samples are not the greedy answers
    assert sampler.generated == 24


def test_reusing_sampler_writes_each_prompts_group_once_a_round_greedy_answer_first(sft_model, monkeypatch):
    import json

    import rulealign.grpo.trainer as training

    calls, real_call = [], training.LaggedSampler.__call__

    def spy(self, prompts, trainer):
        out = real_call(self, prompts, trainer)
        greedy = self._generate(out["prompt_ids"], trainer, True)
        self.generated -= len(greedy)  # the spy's own check is not the sampler's work
        calls.append((trainer.state.global_step, [repr(p) for p in prompts], out["completion_ids"], greedy))
        return out

    monkeypatch.setattr(training.LaggedSampler, "__call__", spy)
    d = sft_model
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=8)
    # 4 prompts (2 completions each) a step over a pool of 8: a round of 4 steps is two passes over the pool
    run_grpo(script, grpo_args(d / "grpo_reuse", sampler_refresh_steps=4, sampler_reuse=True, sampler_greedy_first=True,
                               max_steps=8, num_generations=2, per_device_train_batch_size=8),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    assert [c[0] for c in calls] == list(range(8))
    for first, last in ((0, 4), (4, 8)):  # each round: every prompt's group written once, served alike twice
        groups: dict[str, list] = {}
        for _, keys, comps, greedy in calls[first:last]:
            for i in range(0, len(keys), 2):
                assert keys[i] == keys[i + 1]  # trl puts a prompt's num_generations copies side by side
                assert comps[i] == greedy[i]  # the group's first completion is the snapshot's greedy answer
                groups.setdefault(keys[i], []).append(comps[i:i + 2])
        assert len(groups) == 8 and all(len(g) == 2 and g[0] == g[1] for g in groups.values())
    manifest = json.loads((d / "grpo_reuse" / "manifest.json").read_text())
    assert manifest["sampler"] == {"completions_written": 32, "completions_served": 64}


def logps_of(trainer, model, out):
    """`model`'s per-token log-probabilities of a GRPO batch's completions, as trl computes them."""
    ids = torch.cat([out["prompt_ids"], out["completion_ids"]], dim=1)
    mask = torch.cat([out["prompt_mask"], out["completion_mask"]], dim=1)
    with torch.no_grad():
        new, _, _ = trainer._get_per_token_logps_and_entropies(model, ids, mask, out["completion_ids"].size(1))
    return new


def test_sampler_ratio_gives_trl_the_samplers_log_probs_equal_to_the_policys_at_each_refresh(sft_model, monkeypatch):
    import rulealign.grpo.trainer as training

    seen, real = [], training.sampler_logps

    def spy(trainer, out, *rest):
        old = real(trainer, out, *rest)
        new = logps_of(trainer, trainer.model, out)
        m = out["completion_mask"].bool()
        assert old.shape == new.shape == out["completion_ids"].shape
        seen.append((trainer.state.global_step, torch.allclose(old[m], new[m], atol=1e-5)))
        return old

    monkeypatch.setattr(training, "sampler_logps", spy)
    d = sft_model
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=32)
    run_grpo(script, grpo_args(d / "grpo_ratio", sampler_refresh_steps=2, sampler_ratio=True, max_steps=3),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    # at a refresh the sampler is the policy (ratio 1); one step later the policy has moved, the sampler has not
    assert seen == [(0, True), (1, False), (2, True)]


def train_both_ways(d, monkeypatch, cut, flag, **trainer_kw):
    """Two 3-step GRPO runs from the SFT checkpoint, `flag` off then on, the rest alike (near-greedy samples: most
    groups are one answer twice); `training.<cut>` spied on: (rows in, rows out) of each batch it cut, and each
    run's trained weights."""
    import rulealign.grpo.trainer as training

    sizes, real = [], getattr(training, cut)

    def spy(inputs):
        out = real(inputs)
        sizes.append((inputs["completion_ids"].size(0), out["completion_ids"].size(0)))
        return out

    monkeypatch.setattr(training, cut, spy)
    weights = {}
    for on in (False, True):
        script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                     pass_rate_filter=False, prompt_pool=32)
        out = d / f"grpo_{flag}{int(on)}"
        run_grpo(script, grpo_args(out, sampler_refresh_steps=2, sampler_ratio=True, verified_bonus=1.0, max_steps=3,
                                   num_generations=2, generation_kwargs={"temperature": 0.1}, **trainer_kw,
                                   **{flag: on}),
                 ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
        weights[on] = AutoModelForCausalLM.from_pretrained(out).state_dict()
    return sizes, weights


def test_skipping_zero_advantage_rows_trains_the_same_weights_from_fewer_rows(sft_model, monkeypatch):
    d = sft_model
    # an unverified answer twice scores alike (advantage 0)
    kept, weights = train_both_ways(d, monkeypatch, "rows_with_gradient", "skip_zero_advantage")
    assert kept and all(n == 16 for n, _ in kept)
    assert sum(k for _, k in kept) < sum(n for n, _ in kept)  # some rows were skipped ...
    moved = [k for k in weights[False] if not torch.equal(weights[False][k], before_sft(d)[k])]
    assert moved
    for k in weights[False]:  # ... and the training is the same, up to rounding
        assert torch.allclose(weights[False][k], weights[True][k], atol=1e-5, rtol=1e-4), k


def test_merging_identical_rows_trains_the_same_weights_from_fewer_rows(sft_model, monkeypatch):
    d = sft_model
    # the greedy answer first: a verified answer twice is one row with twice the advantage
    sizes, weights = train_both_ways(d, monkeypatch, "merge_identical_rows", "merge_identical", sampler_reuse=True,
                                     sampler_greedy_first=True, skip_zero_advantage=True)
    assert len(sizes) == 3
    assert sum(k for _, k in sizes) < sum(n for n, _ in sizes)  # some rows were merged ...
    assert any(not torch.equal(weights[True][k], before_sft(d)[k]) for k in weights[True])
    for k in weights[False]:  # ... and the training is the same, up to rounding
        assert torch.allclose(weights[False][k], weights[True][k], atol=1e-5, rtol=1e-4), k


def test_merge_identical_rows_scales_each_kept_rows_advantage_by_its_copies():
    from rulealign.grpo.rows import merge_identical_rows

    p = torch.tensor([[0, 5, 6], [0, 5, 6], [7, 5, 6], [0, 5, 6]])
    batch = {"prompt_ids": p, "prompt_mask": (p != 0).long(),
             "completion_ids": torch.tensor([[1, 2, 0], [1, 2, 0], [1, 2, 0], [1, 3, 4]]),
             "completion_mask": torch.tensor([[1, 1, 0], [1, 1, 0], [1, 1, 0], [1, 1, 1]]),
             "advantages": torch.tensor([0.5, 0.5, 0.5, -1.0])}
    out = merge_identical_rows(batch)
    # rows 0 and 1 are one prompt's same answer: one row, advantage doubled; row 2 is another prompt's
    assert out["completion_ids"].tolist() == [[1, 2, 0], [1, 2, 0], [1, 3, 4]]
    assert out["advantages"].tolist() == [1.0, 0.5, -1.0]
    assert out["prompt_ids"].tolist() == [[0, 5, 6], [7, 5, 6], [0, 5, 6]]
    # the same tokens with other advantages (per-token credit) are not one row
    batch["advantages"] = torch.tensor([[0.5, 0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-1.0, -1.0, -1.0]])
    assert merge_identical_rows(batch)["completion_ids"].size(0) == 4


def test_loss_buckets_train_the_same_weights_from_fewer_padded_cells(sft_model, monkeypatch):
    import rulealign.grpo.trainer as training

    d = sft_model
    cells, real = [], training.length_buckets

    def spy(inputs, buckets):
        out = real(inputs, buckets)
        size = inputs["completion_ids"].size(0)
        cells.append((size * (inputs["prompt_ids"].size(1) + inputs["completion_ids"].size(1)),
                      sum(p["completion_ids"].size(0) * (p["prompt_ids"].size(1) + p["completion_ids"].size(1))
                          for p in out), sum(p["completion_ids"].size(0) for p in out), size))
        return out

    monkeypatch.setattr(training, "length_buckets", spy)
    weights = {}
    for buckets in (1, 3):
        script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                     pass_rate_filter=False, prompt_pool=32)
        out = d / f"grpo_buckets{buckets}"
        # plain SGD: the update is the gradient (Adam would magnify rounding where a gradient is about 0)
        run_grpo(script, grpo_args(out, max_steps=3, num_generations=2, generation_kwargs={"temperature": 1.0},
                                   sampler_refresh_steps=2, sampler_ratio=True, verified_bonus=1.0,
                                   skip_zero_advantage=True, loss_buckets=buckets, optim="sgd", learning_rate=0.1),
                 ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
        weights[buckets] = AutoModelForCausalLM.from_pretrained(out).state_dict()
    assert len(cells) == 3  # one cut a step, only with buckets
    assert all(rows == size for _, _, rows, size in cells)  # every row in exactly one bucket ...
    assert sum(after for _, after, _, _ in cells) < sum(before for before, _, _, _ in cells)  # ... less padding ...
    assert any(not torch.equal(weights[3][k], before_sft(d)[k]) for k in weights[3])
    for k in weights[1]:  # ... and the training is the same, up to rounding
        assert torch.allclose(weights[1][k], weights[3][k], atol=1e-5, rtol=1e-4), k


def test_length_buckets_sort_rows_by_completion_length_and_trim_each_bucket(tmp_path):
    from rulealign.grpo.rows import length_buckets

    lengths = [5, 1, 3, 2, 6, 4]
    cmask = torch.tensor([[1] * n + [0] * (6 - n) for n in lengths])
    batch = {"prompt_ids": torch.ones(6, 2, dtype=torch.long), "prompt_mask": torch.ones(6, 2, dtype=torch.long),
             "completion_ids": cmask.clone(), "completion_mask": cmask, "advantages": torch.arange(6.0)}
    parts = length_buckets(batch, 2)
    assert [p["completion_mask"].sum(dim=1).tolist() for p in parts] == [[1, 3, 2], [5, 6, 4]]
    assert [p["completion_ids"].size(1) for p in parts] == [3, 6]
    assert sorted(sum((p["advantages"].tolist() for p in parts), [])) == list(range(6))
    assert length_buckets(batch, 4) == [batch]  # fewer than two rows a bucket: whole
    with pytest.raises(ValueError, match="loss_buckets=0; allowed: an integer >= 1"):
        grpo_args(tmp_path, loss_buckets=0)
    with pytest.raises(ValueError, match="loss_buckets=2 sums .*loss_type='grpo'; allowed: loss_type 'dapo'"):
        grpo_args(tmp_path, loss_buckets=2, loss_type="grpo")


def test_drop_confident_zeroes_only_the_sure_verified_rows_of_groups_that_scored_alike():
    import math

    from rulealign.grpo.rows import drop_confident

    sure, unsure = math.log(0.999), math.log(0.9)
    logps = torch.tensor([[sure, sure, -9.0],      # verified, alike, sure (the -9 is padding)
                          [sure, unsure, sure],    # verified, alike, one token unsure
                          [sure, sure, sure],      # verified, but its group scored apart (GRPO's advantage 0.5)
                          [sure, sure, sure]])     # sure, alike, not the rules' trace
    mask = torch.tensor([[1, 1, 0], [1, 1, 1], [1, 1, 1], [1, 1, 1]])
    base = torch.tensor([0.0, 0.0, 0.5, 0.0])
    adv = base[:, None].expand(-1, 3) + torch.tensor([1.0, 1.0, 1.0, 0.0])[:, None]
    out, drop = drop_confident(adv, base, [None, None, None, 1], logps, mask, eps=0.01)
    assert drop.tolist() == [True, False, False, False]
    assert out[0].tolist() == [0.0, 0.0, 0.0] and torch.equal(out[1:], adv[1:])
    # eps below the sampler's doubt: nothing is dropped
    assert not drop_confident(adv, base, [None, None, None, 1], logps, mask, eps=1e-4)[1].any()


def test_skip_confident_drops_sure_verified_rows_from_the_loss(sft_model, monkeypatch):
    import rulealign.grpo.trainer as training

    dropped, real = [], training.drop_confident

    def spy(*a):
        out = real(*a)
        dropped.append(int(out[1].sum()))
        return out

    monkeypatch.setattr(training, "drop_confident", spy)
    d = sft_model
    kept = {}
    for eps in (0.0, 0.9):
        sizes, real_cut = [], training.rows_with_gradient

        def cut(inputs, sizes=sizes, real_cut=real_cut):
            out = real_cut(inputs)
            sizes.append(out["completion_ids"].size(0))
            return out

        monkeypatch.setattr(training, "rows_with_gradient", cut)
        script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                     pass_rate_filter=False, prompt_pool=32)
        out = d / f"grpo_confident{eps}"
        run_grpo(script, grpo_args(out, sampler_refresh_steps=2, sampler_ratio=True, verified_bonus=1.0, max_steps=3,
                                   num_generations=2, generation_kwargs={"temperature": 0.1},
                                   skip_zero_advantage=True, skip_confident=eps),
                 ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
        monkeypatch.setattr(training, "rows_with_gradient", real_cut)
        kept[eps] = sum(sizes)
        logs = [h for h in json.loads((out / "manifest.json").read_text())["log_history"] if "loss" in h]
        assert ("credit/confident_dropped" in logs[0]) == bool(eps)
    assert len(dropped) == 3 and sum(dropped) > 0  # only the eps run calls it, and it drops verified rows ...
    assert kept[0.9] < kept[0.0]  # ... which then leave the forward and backward passes


def test_skip_confident_refuses_a_run_without_the_terms_it_reads(tmp_path):
    ok = dict(sampler_refresh_steps=2, sampler_ratio=True, verified_bonus=1.0, skip_zero_advantage=True)
    assert grpo_args(tmp_path, skip_confident=0.01, **ok).skip_confident == 0.01
    for name in ("verified_bonus", "sampler_ratio", "skip_zero_advantage"):
        with pytest.raises(ValueError, match=f"skip_confident=0.01 reads .*{name}=.*allowed: {name} set with it"):
            grpo_args(tmp_path, skip_confident=0.01, **{**ok, name: 0.0 if name == "verified_bonus" else False})
    with pytest.raises(ValueError, match=r"skip_confident=1.0; allowed: a number in \[0, 1\)"):
        grpo_args(tmp_path, skip_confident=1.0, **ok)


def test_round_fresh_optimizer_restarts_adams_state_at_each_rounds_first_step(sft_model, monkeypatch):
    import rulealign.grpo.trainer as training

    seen, real = [], training.fresh_optimizer_callback

    def spy(steps):
        cb = real(steps)
        inner_begin = cb.on_step_begin

        def on_step_begin(args, state, control, optimizer=None, **kw):
            inner_begin(args, state, control, optimizer=optimizer, **kw)
            opt = getattr(optimizer, "optimizer", optimizer)
            seen.append((state.global_step, max((int(v["step"]) for v in opt.state.values() if "step" in v),
                                                default=0)))

        cb.on_step_begin = on_step_begin
        return cb

    monkeypatch.setattr(training, "fresh_optimizer_callback", spy)
    d = sft_model
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=32)
    run_grpo(script, grpo_args(d / "grpo_fresh_opt", sampler_refresh_steps=2, round_fresh_optimizer=True, max_steps=4),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    # AdamW's step count before each step: it starts anew at step 2, the second round's first
    assert seen == [(0, 0), (1, 1), (2, 0), (3, 1)]
    with pytest.raises(ValueError, match="round_fresh_optimizer=true needs a lagged sampler"):
        grpo_args(d / "x", round_fresh_optimizer=True)


def before_sft(d):
    return AutoModelForCausalLM.from_pretrained(d / "sft").state_dict()


def test_skip_zero_advantage_refuses_the_trl_settings_where_it_would_change_the_gradient(tmp_path):
    for kw, name in (({"beta": 0.04}, "beta"), ({"loss_type": "grpo"}, "loss_type"),
                     ({"top_entropy_quantile": 0.2}, "top_entropy_quantile")):
        with pytest.raises(ValueError, match=f"skip_zero_advantage=true changes the gradient with {name}=.*or "
                                             "skip_zero_advantage=false"):
            grpo_args(tmp_path, skip_zero_advantage=True, merge_identical=True, **kw)
    with pytest.raises(ValueError, match="merge_identical=true changes the gradient with loss_type=.*or "
                                         "merge_identical=false"):
        grpo_args(tmp_path, merge_identical=True, loss_type="grpo")
    assert grpo_args(tmp_path, skip_zero_advantage=True, merge_identical=True).merge_identical

def test_round_sampler_draws_each_rounds_chunks_from_its_own_block_in_shuffled_passes():
    from rulealign.grpo.sampler import RoundSampler

    s = RoundSampler(list(range(30)), pool=10, steps=5, mini_repeat_count=2, batch_size=4, repeat_count=1,
                     steps_per_chunk=1, seed=3)
    order = s.order()
    assert len(order) == 15 and all(len(c) == 4 for c in order)
    for r in range(3):
        chunks = order[5 * r: 5 * r + 5]
        assert all(10 * r <= i < 10 * r + 10 for c in chunks for i in c)
        # a pass over a block of 10 gives two chunks of 4 (its last 2 prompts dropped); no prompt twice in a pass
        for a in range(0, 4, 2):
            assert len(set(chunks[a]) | set(chunks[a + 1])) == 8
    assert order == RoundSampler(list(range(30)), 10, 5, 2, 4, 1, 1, seed=3).order()  # seeded: a resume sees it
    assert order != RoundSampler(list(range(30)), 10, 5, 2, 4, 1, 1, seed=4).order()
    flat = list(s)
    assert len(flat) == len(s) == 15 * 4 * 2 and flat[:4] == [order[0][0]] * 2 + [order[0][1]] * 2
    with pytest.raises(ValueError, match="sampler_refresh_steps=5 optimizer steps is 2.5 generation batches"):
        RoundSampler(list(range(30)), 10, 5, 2, 4, 1, steps_per_chunk=2, seed=3)
    with pytest.raises(ValueError, match="more than a round's prompt_pool=10"):
        RoundSampler(list(range(30)), 10, 5, 2, 12, 1, 1, seed=3)


def test_fresh_pool_rounds_train_on_disjoint_prompts_and_the_error_names_the_fields(sft_model, monkeypatch):
    import rulealign.grpo.trainer as training

    steps, real_call = [], training.LaggedSampler.__call__

    def spy(self, prompts, trainer):
        steps.append((trainer.state.global_step, {repr(p) for p in prompts}))
        return real_call(self, prompts, trainer)

    monkeypatch.setattr(training.LaggedSampler, "__call__", spy)
    d = sft_model
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=8)
    run_grpo(script, grpo_args(d / "grpo_fresh", sampler_refresh_steps=2, sampler_reuse=True, sampler_fresh_pool=True,
                               max_steps=6, num_generations=2, per_device_train_batch_size=8),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    assert [s for s, _ in steps] == list(range(6))
    rounds = [steps[0][1] | steps[1][1], steps[2][1] | steps[3][1], steps[4][1] | steps[5][1]]
    assert all(len(r) == 8 for r in rounds)  # 4 prompts a step, a pool of 8 a round: one pass over it
    assert not (rounds[0] & rounds[1]) and not (rounds[1] & rounds[2]) and not (rounds[0] & rounds[2])
    manifest = json.loads((d / "grpo_fresh" / "manifest.json").read_text())
    assert manifest["prompts"]["pool"] == 24 and manifest["prompts"]["rounds"] == 3
    with pytest.raises(ValueError, match=r"needs prompt_pool x rounds = 9000 x 3 training states; train_data="):
        run_grpo(GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                     pass_rate_filter=False, prompt_pool=9000),
                 grpo_args(d / "grpo_fresh_bad", max_steps=6, sampler_refresh_steps=2, sampler_fresh_pool=True),
                 ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    with pytest.raises(ValueError, match="sampler_fresh_pool=true draws each round's prompts from its own block"):
        run_grpo(GRPOScriptArguments(train_data=str(d / "states"), pass_rate_filter=True),
                 grpo_args(d / "grpo_fresh_bad2", max_steps=6, sampler_refresh_steps=2, sampler_fresh_pool=True),
                 ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))


def test_reused_completions_get_the_samplers_log_probs_computed_once_a_round(sft_model, monkeypatch):
    import rulealign.grpo.trainer as training

    seen, real = [], training.sampler_logps

    def spy(trainer, out, *rest):
        old = real(trainer, out, *rest)
        new = logps_of(trainer, trainer.rollout_func.snapshot, out)
        m = out["completion_mask"].bool()
        seen.append(torch.allclose(old[m], new[m], atol=1e-5))
        return old

    monkeypatch.setattr(training, "sampler_logps", spy)
    d = sft_model
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=8)
    run_grpo(script, grpo_args(d / "grpo_ratio_reuse", sampler_refresh_steps=4, sampler_reuse=True, sampler_ratio=True,
                               max_steps=8, num_generations=2, per_device_train_batch_size=8),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    assert seen == [True] * 8  # every step, cached or not, the round's sampler's own log-probs
    manifest = json.loads((d / "grpo_ratio_reuse" / "manifest.json").read_text())
    assert manifest["sampler"] == {"completions_written": 32, "completions_served": 64, "logps_computed": 32}


def test_sampler_reuse_or_greedy_first_without_a_lagged_sampler_is_an_error_naming_both_fields():
    for name in ("sampler_reuse", "sampler_greedy_first", "sampler_ratio", "sampler_fresh_pool"):
        with pytest.raises(ValueError, match=f"{name}=true needs a lagged sampler; allowed: sampler_refresh_steps"):
            grpo_args("x", **{name: True})


def test_sampler_refresh_steps_outside_its_values_is_an_error_naming_it():
    with pytest.raises(ValueError, match="sampler_refresh_steps=-1; allowed: an integer >= 0"):
        grpo_args("x", sampler_refresh_steps=-1)


def test_sampler_refresh_steps_with_vllm_is_an_error_naming_both_fields(tmp_path):
    with pytest.raises(ValueError, match="sampler_refresh_steps=2 .*use_vllm=true; allowed: use_vllm=false"):
        grpo_args(tmp_path / "out", sampler_refresh_steps=2, use_vllm=True)
    assert not (tmp_path / "out").exists()


def test_symbol_shuffle_deals_the_letters_anew_each_step_and_saves_the_sfts_deal(sft_model, tmp_path):
    import shutil

    from transformers import AutoTokenizer

    from rulealign.models import symbol_token_ids, symbol_vectors, write_symbol_marker

    d = sft_model
    src = tmp_path / "sft"
    shutil.copytree(d / "sft", src)
    tok = AutoTokenizer.from_pretrained(src)
    ids = symbol_token_ids(tok)
    write_symbol_marker(src, tok, std=0.05, seed=5)  # as a `symbol_embeddings: shuffled` SFT leaves it
    V = symbol_vectors(len(ids), 64, 0.05, 5)
    model = AutoModelForCausalLM.from_pretrained(src)
    with torch.no_grad():
        model.get_input_embeddings().weight[ids] = V  # the saved deal: vector i to letter i
    model.save_pretrained(src)
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=32, symbol_shuffle=True)
    with pytest.raises(ValueError, match=r"symbol_shuffle=true needs a checkpoint trained with symbol_embeddings"):
        run_grpo(script, grpo_args(tmp_path / "none"), ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    with pytest.raises(ValueError, match=r"symbol_shuffle needs a generation every step; steps_per_generation=2"):
        run_grpo(script, grpo_args(tmp_path / "bad", generation_batch_size=32),
                 ModelConfig(model_name_or_path=str(src), dtype="float32"))
    deals = []

    class Spy(transformers.TrainerCallback):  # after the shuffle callback's own on_step_begin
        def on_step_begin(self, args, state, control, model=None, **kw):
            rows = model.get_input_embeddings().weight[ids].detach()
            deals.append((rows[:, None, :] - V[None]).abs().sum(-1).argmin(1).tolist())

    real = transformers.Trainer.__init__

    def with_spy(self, *a, callbacks=None, **kw):
        real(self, *a, callbacks=[*(callbacks or []), Spy()], **kw)

    import unittest.mock

    with unittest.mock.patch.object(transformers.Trainer, "__init__", with_spy):
        run_grpo(script, grpo_args(tmp_path / "ok", max_steps=2), ModelConfig(model_name_or_path=str(src),
                                                                              dtype="float32"))
    assert len(deals) == 2 and deals[0] != deals[1] and sorted(deals[0]) == list(range(len(ids)))
    after = AutoModelForCausalLM.from_pretrained(tmp_path / "ok").get_input_embeddings().weight[ids].detach()
    assert torch.allclose(after, V)  # the deal the SFT saved, not the last step's


def _pool_rows(d):
    from datasets import load_from_disk

    return list(load_from_disk(str(d / "states"))["train"])


def test_grpo_missing_sft_checkpoint_names_the_field_and_the_fix(tmp_path):
    script = GRPOScriptArguments(train_data=str(tmp_path / "states"), eval_states=str(tmp_path / "states"))
    missing = str(tmp_path / "runs" / "tiny-cpu" / "sft")
    with pytest.raises(FileNotFoundError, match=r"model_name_or_path=.*does not exist; train it first.*rulealign run"):
        run_grpo(script, grpo_args(tmp_path / "grpo"), ModelConfig(model_name_or_path=missing))


def test_near_threshold_prompts_follow_the_recipe_style_and_units():
    """The GRPO prompt source used to hard-code compact prompts and unit Q."""
    from rulealign.stages.grpo import build_grpo_prompts

    args = GRPOScriptArguments(prompt_source="near_threshold", prompt_pool=200, pass_rate_filter=False,
                               prompt_style="full", prompt_spec_fraction=0.5, prompt_pool_unit_share=0.5)
    ds, stats = build_grpo_prompts(args, None, None, seed=1)
    assert stats["pool"] == 200 and all(p[0]["role"] == "system" for p in ds["prompt"])
    assert len(set(ds["unit"])) > 20 and "F" not in "".join(ds["unit"])
    compact, _ = build_grpo_prompts(GRPOScriptArguments(prompt_source="near_threshold", prompt_pool=50,
                                                        pass_rate_filter=False), None, None, seed=1)
    assert all(len(p) == 1 and p[0]["content"].startswith("T=") for p in compact["prompt"])


def test_pass_rate_filter_splits_the_pool_across_ranks_and_gathers_every_count(monkeypatch):
    """Under `accelerate launch` each rank samples its own slice of the prompt pool; the gathered counts are those
    of every row, so all ranks keep the same prompts (as one process would, with its own seeds per slice)."""
    from types import SimpleNamespace

    import accelerate
    import accelerate.utils

    from rulealign.agents import Decision
    from rulealign.stages.grpo import _sampled_hits

    rows = [{"i": i, "expert_action": i % 5 - 2} for i in range(11)]
    seen: dict[int, list[int]] = {}

    class Agent:  # right on rows whose index is not a multiple of 3, and records which rows each rank sampled
        def __init__(self, rank):
            self.rank = rank

        def act(self, rs, do_sample, seed):
            seen.setdefault(self.rank, []).extend(r["i"] for r in rs)
            return [Decision("", r["expert_action"] if r["i"] % 3 else 9, 1, 0.0) for r in rs]

    one = _sampled_hits(Agent(-1), rows, 2, seed=0)  # one process
    assert one.tolist() == [0.0 if i % 3 == 0 else 2.0 for i in range(11)]
    local: dict[int, list] = {}
    for stage in ("local", "gathered"):
        out = {}
        for rank in (0, 1):
            monkeypatch.setattr(accelerate, "PartialState", lambda rank=rank: SimpleNamespace(num_processes=2,
                                                                                             process_index=rank))
            if stage == "local":
                monkeypatch.setattr(accelerate.utils, "gather_object", lambda pairs, rank=rank: local.setdefault(
                    rank, list(pairs)))
            else:
                monkeypatch.setattr(accelerate.utils, "gather_object", lambda pairs: local[0] + local[1])
            out[rank] = _sampled_hits(Agent(rank), rows, 2, seed=0)
    assert sorted(seen[0][:6] + seen[1][:5]) == list(range(11))  # disjoint slices that cover the pool
    assert set(seen[0]) & set(seen[1]) == set()
    assert out[0].tolist() == out[1].tolist() == one.tolist()  # every rank sees every row's count




def test_select_round_ships_the_round_with_the_fewest_validation_errors(sft_model, monkeypatch, tmp_path):
    import json

    from safetensors.torch import load_file

    import rulealign.stages.grpo as stage

    d = sft_model
    val = tmp_path / "val"
    main(["states", "--n", "40", "--n_test", "12", "--seed", "3", "--out", str(val)])
    real, calls = stage.evaluate_heldout, []

    def scored(model, tok, rows, *a, **kw):  # the real decisions; round 2 of 3 made the fewest errors
        res = real(model, tok, rows, *a, **kw)
        calls.append(len(rows))
        return {**res, "errors": {1: 5, 2: 3, 3: 4}[len(calls)]}

    monkeypatch.setattr(stage, "evaluate_heldout", scored)
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=8, select_round=True, select_states=str(val),
                                 select_n=10)
    out = d / "grpo_select"
    run_grpo(script, grpo_args(out, sampler_refresh_steps=1, sampler_fresh_pool=True, max_steps=3, num_generations=2,
                               per_device_train_batch_size=8, save_strategy="steps", save_steps=1,
                               learning_rate=5e-2),
             ModelConfig(model_name_or_path=str(d / "sft"), dtype="float32"))
    assert calls == [10, 10, 10]
    sel = json.loads((out / "manifest.json").read_text())["round_selection"]
    assert sel == {"errors": {"checkpoint-1": 5, "checkpoint-2": 3, "checkpoint-3": 4}, "n": 10,
                   "selected": "checkpoint-2", "last": "checkpoint-3"}
    shipped = load_file(str(out / "model.safetensors"))
    second, third = (load_file(str(out / f"checkpoint-{k}" / "model.safetensors")) for k in (2, 3))
    assert all(torch.equal(v, second[k]) for k, v in shipped.items())
    assert any(not torch.equal(v, third[k]) for k, v in shipped.items())
    rows = [json.loads(line) for line in (out / "select_decisions.jsonl").read_text().splitlines()]
    assert [r["checkpoint"] for r in rows] == ["checkpoint-1"] * 10 + ["checkpoint-2"] * 10 + ["checkpoint-3"] * 10
    assert all("completion" in r and "expert_action" in r for r in rows)


def test_select_round_refuses_the_judged_set_a_missing_split_or_a_run_without_rounds(sft_model, tmp_path):
    d = sft_model
    with pytest.raises(ValueError, match="select_round=true .*select_states='' names none"):
        GRPOScriptArguments(train_data="x", eval_states="s", select_round=True)
    with pytest.raises(ValueError, match="select_states='s' is eval_states, the judged held-out set"):
        GRPOScriptArguments(train_data="x", eval_states="s", select_round=True, select_states="s")
    with pytest.raises(ValueError, match="select_n=0; allowed: an integer >= 1"):
        GRPOScriptArguments(train_data="x", eval_states="s", select_round=True, select_states="v", select_n=0)
    script = GRPOScriptArguments(train_data=str(d / "states"), eval_states=str(d / "states"), eval_n=0,
                                 pass_rate_filter=False, prompt_pool=8, select_round=True, select_states=str(tmp_path))
    with pytest.raises(ValueError, match="select_round=true picks among the rounds' checkpoints; rounds=1"):
        run_grpo(script, grpo_args(tmp_path / "g", max_steps=2), ModelConfig(model_name_or_path=str(d / "sft"),
                                                                             dtype="float32"))
