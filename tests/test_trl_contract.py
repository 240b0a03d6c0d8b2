"""The trl methods rulealign overrides or calls are private, so a trl release may change them without notice:
this fails loudly, naming the method, when one's parameters change (pyproject.toml bounds trl to the versions
tested; a new trl is adopted by rerunning this and the GRPO/SFT tests, then moving the bound)."""

import inspect

import pytest
from trl import GRPOTrainer, SFTTrainer
from trl.trainer import utils

# the leading parameters each use relies on, in order (trl may add optional ones after them)
CONTRACT = {
    # overridden by rulealign.grpo.trainer.RuleGRPOTrainer
    (GRPOTrainer, "__init__"): ["self", "model", "reward_funcs", "args", "train_dataset", "eval_dataset",
                                "processing_class", "reward_processing_classes", "callbacks"],
    (GRPOTrainer, "_generate_and_score_completions"): ["self", "inputs"],
    (GRPOTrainer, "_get_train_sampler"): ["self", "dataset"],
    (GRPOTrainer, "_compute_loss"): ["self", "model", "inputs"],
    # called by rulealign.grpo.sampler
    (GRPOTrainer, "_tokenize_prompts"): ["self", "prompts"],
    (GRPOTrainer, "_get_per_token_logps_and_entropies"): ["self", "model", "input_ids", "attention_mask",
                                                          "logits_to_keep", "batch_size"],
    (utils, "pad"): ["tensors", "padding_value", "padding_side"],
    (utils, "add_fused_lm_head"): ["model", "temperature", "cast_lm_head_to_fp32"],
    # overridden by rulealign.sft_trainer's LogitsLossSFTTrainer
    (SFTTrainer, "compute_loss"): ["self", "model", "inputs", "return_outputs", "num_items_in_batch"],
}


@pytest.mark.parametrize("owner,name", list(CONTRACT), ids=[f"{getattr(o, '__name__', o)}.{n}" for o, n in CONTRACT])
def test_overridden_or_called_trl_method_keeps_its_signature(owner, name):
    fn = getattr(owner, name, None)
    assert fn is not None, f"trl no longer has {owner.__name__}.{name}: rulealign overrides or calls it"
    params = list(inspect.signature(fn).parameters)
    want = CONTRACT[(owner, name)]
    assert params[: len(want)] == want, (f"trl's {owner.__name__}.{name} now takes {params}; rulealign relies on "
                                         f"{want} (see rulealign/grpo/trainer.py, rulealign/sft_trainer.py)")
    if name == "__init__":
        assert "rollout_func" in params, "GRPOTrainer no longer takes rollout_func: the lagged sampler needs it"


def test_the_grpo_trainer_fields_rulealign_reads_exist():
    """RuleGRPOTrainer reads these trainer attributes that trl sets (not public API either)."""
    from rulealign.grpo import RuleGRPOConfig

    args = RuleGRPOConfig(output_dir="x", use_cpu=True, bf16=False)
    for field in ("generation_batch_size", "steps_per_generation", "num_iterations", "beta", "loss_type",
                  "top_entropy_quantile", "generation_kwargs", "cast_lm_head_to_fp32", "use_vllm"):
        assert hasattr(args, field), f"GRPOConfig has no {field}"
    src = inspect.getsource(GRPOTrainer.__init__)
    for attr in ("self.rollout_func", "self.num_generations", "self.generation_config", "self.eos_token_ids"):
        assert attr in src or attr in inspect.getsource(GRPOTrainer), f"GRPOTrainer sets no {attr}"
