import json

import pytest
import torch
from transformers import AutoModelForCausalLM, AutoTokenizer
from trl import ModelConfig, SFTConfig

from rulealign.cli import main
from rulealign.models import TinyModelConfig, build_tiny_model
from rulealign.stages.sft import ActionScriptArguments, run_sft
from rulealign.teachers import RuleTeacher


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("m") / "tiny"
    build_tiny_model(TinyModelConfig(out=str(out), hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
                                     num_key_value_heads=2, intermediate_size=64, corpus_states=500))
    return out


@pytest.fixture(scope="module")
def hinted_traces(tmp_path_factory):
    """Rule-teacher traces with a quarter of hinted rows, as an in-memory Dataset of prompt/completion."""
    from datasets import Dataset, load_from_disk

    tmp = tmp_path_factory.mktemp("hinted")
    states, traces = tmp / "states", tmp / "traces"
    main(["states", "--n", "200", "--n_test", "4", "--seed", "3", "--out", str(states)])
    main(["traces", "--states", str(states), "--out", str(traces), "--n", "24", "--hinted_fraction", "0.25"])
    return Dataset.from_list(load_from_disk(str(traces))["train"].select_columns(["prompt", "completion"]).to_list())


def test_tiny_model_round_trips(tiny):
    tok = AutoTokenizer.from_pretrained(tiny)
    model = AutoModelForCausalLM.from_pretrained(tiny)
    assert model.config.model_type == "qwen2" and tok.padding_side == "left"
    trace = RuleTeacher().trace(dict(T=25.3, T_low=23.0, T_high=27.0, T_safe_low=20.0, T_safe_high=30.0, a_prev=-1))
    ids = tok(trace)["input_ids"]
    assert tok.decode(ids, skip_special_tokens=True) == trace  # tags survive skip_special_tokens
    digits = [t for t in tok.convert_ids_to_tokens(tok("+25.3 -07.1")["input_ids"]) if any(c.isdigit() for c in t)]
    assert all(len(t) == 1 for t in digits)  # one token per digit
    chat = tok.apply_chat_template([{"role": "user", "content": "T=+25.3"}], tokenize=False,
                                   add_generation_prompt=True)
    assert chat.endswith("<|im_start|>assistant\n")
    assert tok.decode(tok("unit=F")["input_ids"]) == "unit=F"  # unseen symbols still encode


def test_tiny_tokenizer_keeps_its_pre_tokenizer_through_save_and_load(tiny, tmp_path):
    """AutoTokenizer alone would load a Qwen2Tokenizer that rebuilds Qwen's pre-tokenizer, so a unit such as `le`
    (a merge of the task's words) became one learned token: unseen symbols then failed where pool ones did not."""
    from rulealign.models import load_tokenizer

    tok = load_tokenizer(str(tiny))
    tok.save_pretrained(tmp_path / "ckpt")  # what every trainer stage does with the tokenizer it was given
    for t in (tok, load_tokenizer(str(tmp_path / "ckpt"))):
        for unit in ("le", "ee", "Ea", "ty", "no", "hi", "lo", "shi", "kWh", "F"):
            assert t.tokenize(f"prev=-2{unit} unit={unit}")[-len(unit):] == list(unit), (unit, type(t).__name__)
            assert t.tokenize(f"<answer>+{unit}</answer>") == ["<answer>", "+", *unit, "</answer>"]
        assert t.padding_side == "left" and t.chat_template and t.eos_token == "<|im_end|>"


def test_sft_changes_parameters_and_lowers_loss(tiny, tmp_path):
    states, traces = tmp_path / "states", tmp_path / "traces"
    main(["states", "--n", "400", "--n_test", "20", "--seed", "1", "--out", str(states)])
    main(["traces", "--states", str(states), "--out", str(traces), "--n", "400"])
    before = {k: v.clone() for k, v in AutoModelForCausalLM.from_pretrained(tiny).state_dict().items()}
    out = tmp_path / "sft"
    args = SFTConfig(output_dir=str(out), use_cpu=True, bf16=False, activation_checkpointing=False, max_steps=30,
                     per_device_train_batch_size=16, learning_rate=3e-3, warmup_steps=0, logging_steps=5,
                     report_to="none", save_strategy="no", max_length=256, disable_tqdm=True)
    run_sft(ActionScriptArguments(train_data=str(traces), eval_states=str(states), eval_n=20), args,
            ModelConfig(model_name_or_path=str(tiny), dtype="float32"))
    after = AutoModelForCausalLM.from_pretrained(out).state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    m = json.loads((out / "manifest.json").read_text())
    losses = [h["loss"] for h in m.get("log_history", []) if "loss" in h] or None
    ev = json.loads((out / "heldout_eval.json").read_text())
    assert ev["n"] == 20 and 0.0 <= ev["accuracy"] <= 1.0 and set(ev["per_rule"]) <= set(
        ["safety_high", "safety_low", "upper_band", "lower_band", "latch_heat", "latch_cool", "default"])
    assert (out / "heldout_decisions.jsonl").exists()
    assert losses is not None and losses[-1] < losses[0]


def test_sft_is_deterministic_for_a_fixed_thread_count(tiny, tmp_path):
    """Same config, same thread count: bit-identical weights (a different thread count changes the float
    reduction order, so the weights differ; README "Decisions")."""
    states, traces = tmp_path / "states", tmp_path / "traces"
    main(["states", "--n", "200", "--n_test", "10", "--seed", "1", "--out", str(states)])
    main(["traces", "--states", str(states), "--out", str(traces), "--n", "200"])
    weights = []
    for k in range(2):
        out = tmp_path / f"sft{k}"
        args = SFTConfig(output_dir=str(out), use_cpu=True, bf16=False, activation_checkpointing=False, max_steps=6,
                         per_device_train_batch_size=16, learning_rate=3e-3, warmup_steps=0, logging_steps=3,
                         report_to="none", save_strategy="no", max_length=256, disable_tqdm=True, seed=42)
        run_sft(ActionScriptArguments(train_data=str(traces), eval_states=str(states), eval_n=0,
                                      symbol_embeddings="shuffled", copy_warmup_steps=2, copy_warmup_rows=32), args,
                ModelConfig(model_name_or_path=str(tiny), dtype="float32"))
        weights.append(AutoModelForCausalLM.from_pretrained(out).state_dict())
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_packed_batches_score_every_trace_as_alone(tiny, tmp_path):
    """BFD packing (the demo's SFT): several traces share a row with their own position ids and a block-diagonal
    mask, so the completion loss of a packed batch equals that of the same traces padded one per row."""
    from datasets import Dataset
    from trl import SFTTrainer

    from rulealign.models import load_tokenizer

    states, traces = tmp_path / "states", tmp_path / "traces"
    main(["states", "--n", "200", "--n_test", "4", "--seed", "2", "--out", str(states)])
    main(["traces", "--states", str(states), "--out", str(traces), "--n", "40", "--hinted_fraction", "0.25"])
    from datasets import load_from_disk

    ds = Dataset.from_list(load_from_disk(str(traces))["train"].select_columns(["prompt", "completion"]).to_list())
    tok = load_tokenizer(str(tiny))
    model = AutoModelForCausalLM.from_pretrained(tiny).eval()
    out = {}
    for pack in (False, True):
        args = SFTConfig(output_dir=str(tmp_path / f"o{pack}"), use_cpu=True, packing=pack, packing_strategy="bfd",
                         max_length=256, per_device_train_batch_size=len(ds), report_to="none", max_steps=1)
        batch = next(iter(SFTTrainer(model=model, args=args, train_dataset=ds, processing_class=tok)
                          .get_train_dataloader()))
        assert ("position_ids" in batch and "attention_mask" not in batch) == pack
        if pack:
            assert batch["input_ids"].shape[0] < len(ds)  # several traces per row
        with torch.no_grad():
            logits = model(**{k: v for k, v in batch.items() if k in ("input_ids", "attention_mask",
                                                                       "position_ids")}).logits[:, :-1]
        labels = batch["labels"][:, 1:]
        nll = torch.nn.functional.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1),
                                                reduction="sum", ignore_index=-100)
        out[pack] = (float(nll), int((labels != -100).sum()))
    assert out[True][1] == out[False][1]  # the same completion tokens carry the loss
    assert out[True][0] == pytest.approx(out[False][0], rel=1e-4)


def test_torch_compile_falls_back_to_eager_without_a_cpu_compiler(tmp_path, monkeypatch, caplog):
    from rulealign.training import compile_or_eager

    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))  # no compiler on PATH
    args = SFTConfig(output_dir=str(tmp_path / "o"), use_cpu=True, bf16=False, torch_compile=True)
    assert args.torch_compile_backend == "inductor"
    with caplog.at_level("WARNING"):
        compile_or_eager("sft", args)
    assert not args.torch_compile and args.torch_compile_backend is None  # accelerate would compile on the backend
    assert "needs a C++ compiler" in caplog.text
    fake = tmp_path / "g++"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    args = SFTConfig(output_dir=str(tmp_path / "o"), use_cpu=True, bf16=False, torch_compile=True)
    compile_or_eager("sft", args)
    assert args.torch_compile and args.torch_compile_backend == "inductor"  # a compiler: compiled as asked


@pytest.mark.parametrize("pack", [False, True])
def test_cpu_logits_loss_equals_trl_fused_lm_head(tiny, hinted_traces, tmp_path, pack):
    """On CPU the SFT stages train with `LogitsLossSFTTrainer` (the loss from the model's logits) instead of trl's
    fused LM head: the same loss, the same gradients, the same token accuracy and entropy, packed or not."""
    from trl import SFTTrainer

    from rulealign.models import load_tokenizer
    from rulealign.sft_trainer import sft_trainer

    ds = hinted_traces
    tok = load_tokenizer(str(tiny))
    got = {}
    for name in ("fused", "logits"):
        model = AutoModelForCausalLM.from_pretrained(tiny)
        args = SFTConfig(output_dir=str(tmp_path / name), use_cpu=True, packing=pack, packing_strategy="bfd",
                         max_length=256, per_device_train_batch_size=len(ds), report_to="none", max_steps=1)
        trainer = (SFTTrainer if name == "fused" else sft_trainer)(model=model, args=args, train_dataset=ds,
                                                                    processing_class=tok)
        assert (type(trainer).__name__ == "LogitsLossSFTTrainer") == (name == "logits")
        batch = next(iter(trainer.get_train_dataloader()))
        n = int((batch["labels"][:, 1:] != -100).sum())
        trainer.model.train()
        loss = trainer.compute_loss(trainer.model, dict(batch), num_items_in_batch=torch.tensor(n))
        loss.backward()
        metrics = {k: v[-1] for k, v in trainer._metrics["train"].items()}
        grads = {k: p.grad.clone() for k, p in model.named_parameters() if p.grad is not None}
        got[name] = (float(loss.detach()), grads, metrics)
    (l1, g1, m1), (l2, g2, m2) = got["fused"], got["logits"]
    assert l2 == pytest.approx(l1, rel=1e-5) and l1 > 0
    assert set(g1) == set(g2) and all(torch.allclose(g1[k], g2[k], rtol=1e-4, atol=1e-6) for k in g1)
    assert m2["mean_token_accuracy"] == pytest.approx(m1["mean_token_accuracy"], abs=1e-6)
    assert m2["entropy"] == pytest.approx(m1["entropy"], rel=1e-4)
    assert m2["num_tokens"] == m1["num_tokens"] > 0


def test_batch_rebalance_micro_batches_take_the_step_one_batch_takes(tiny, hinted_traces, tmp_path):
    """The recipes' `train_sampling_strategy: batch_rebalance` cuts each optimizer step's rows into length-sorted
    micro-batches (less padding). With the loss divided by the whole step's completion tokens the step is the one
    a single batch of the same rows takes: same loss, same updated weights; and the micro-batches pad less."""
    from rulealign.models import load_tokenizer
    from rulealign.sft_trainer import sft_trainer

    ds = hinted_traces.select(range(24))
    # 24 rows: one optimizer step holds every row, in both arms
    tok = load_tokenizer(str(tiny))
    got = {}
    for accum in (1, 3):
        torch.manual_seed(0)
        model = AutoModelForCausalLM.from_pretrained(tiny)
        args = SFTConfig(output_dir=str(tmp_path / f"a{accum}"), use_cpu=True, max_length=256, report_to="none",
                         per_device_train_batch_size=len(ds) // accum, gradient_accumulation_steps=accum,
                         train_sampling_strategy="batch_rebalance" if accum > 1 else "random", max_steps=1,
                         optim="sgd", learning_rate=0.5, lr_scheduler_type="constant", seed=5, save_strategy="no",
                         activation_checkpointing=False, bf16=False)  # as the recipes train
        # SGD: the update is the gradient scaled (Adam's first step divides by |g| + eps, so float-level gradient
        # differences on near-zero entries would show as differences of the whole learning rate)
        trainer = sft_trainer(model=model, args=args, train_dataset=ds, processing_class=tok)
        micro, _ = trainer.get_batch_samples(iter(trainer.get_train_dataloader()), accum, trainer.args.device)
        assert len(micro) == accum and sum(len(mb["input_ids"]) for mb in micro) == len(ds)
        padded = sum(int(mb["input_ids"].numel()) for mb in micro)
        result = trainer.train()
        got[accum] = (result.training_loss, {k: p.detach().clone() for k, p in model.named_parameters()}, padded)
    (l1, w1, pad1), (l3, w3, pad3) = got[1], got[3]
    assert l3 == pytest.approx(l1, rel=1e-5)
    w0 = AutoModelForCausalLM.from_pretrained(tiny).state_dict()
    step = {k: float((w1[k] - w0[k]).norm()) for k in w1}
    assert sum(step.values()) > 0.1  # the step moved the weights
    # the same update up to float rounding (other padding, other summation order)
    assert all(float((w3[k] - w1[k]).norm()) <= 1e-5 * step[k] + 1e-7 for k in w1)
    assert pad3 < pad1


def test_a_model_trained_by_a_compiled_trainer_is_compiled_again_by_the_next(tiny, tmp_path):
    """The SFT stage trains the drills, then the traces, on one model. torch.compile's wrapper passes accelerate's
    `_is_accelerate_prepared` mark on to the bare model, so the traces' trainer skipped compiling (eager speed);
    `training.release_model` clears the mark."""
    from accelerate import Accelerator
    from accelerate.state import AcceleratorState
    from accelerate.utils import TorchDynamoPlugin
    from accelerate.utils.other import is_compiled_module

    from rulealign.training import release_model

    model = AutoModelForCausalLM.from_pretrained(tiny)
    AcceleratorState._reset_state(reset_partial_state=True)  # the state is a process-wide singleton
    try:
        acc = Accelerator(cpu=True, dynamo_plugin=TorchDynamoPlugin(backend="inductor"))
        assert is_compiled_module(acc.prepare_model(model))  # the drills' trainer (torch.compile is lazy)
        release_model(model)
        assert is_compiled_module(acc.prepare_model(model))
        release_model(AutoModelForCausalLM.from_pretrained(tiny))  # an unprepared model: nothing to clear
    finally:
        AcceleratorState._reset_state(reset_partial_state=True)


def test_ensure_tiny_model_builds_the_sizes_asked_rebuilds_on_a_change_and_leaves_a_users_model(tmp_path):
    from types import SimpleNamespace

    from rulealign.training import ensure_tiny_model

    out = tmp_path / "tiny"
    args = SimpleNamespace(build_tiny_model=True, tiny_hidden_size=32, tiny_layers=1, tiny_intermediate_size=48,
                           tiny_tokenizer="task")
    where = SimpleNamespace(model_name_or_path=str(out))
    ensure_tiny_model(args, where)
    cfg = json.loads((out / "config.json").read_text())
    assert (cfg["hidden_size"], cfg["num_hidden_layers"], cfg["intermediate_size"]) == (32, 1, 48)
    built = (out / "model.safetensors").stat().st_mtime_ns
    ensure_tiny_model(args, where)  # the same sizes: the built model is kept
    assert (out / "model.safetensors").stat().st_mtime_ns == built
    args.tiny_intermediate_size = 96  # a changed size must not train the old architecture
    ensure_tiny_model(args, where)
    assert json.loads((out / "config.json").read_text())["intermediate_size"] == 96
    user = tmp_path / "user"  # a folder that is not a tiny-model artifact is the user's model, used as it is
    user.mkdir()
    (user / "config.json").write_text("{}")
    ensure_tiny_model(args, SimpleNamespace(model_name_or_path=str(user)))
    assert [p.name for p in user.iterdir()] == ["config.json"]
