# GRPO of the tiny SFT checkpoint with the docs/method.md §4 reward table, on CPU.
# Model
model_name_or_path: runs/tiny-cpu/sft
dtype: float32
# Data: GRPO prompts are training states (never the held-out split), filtered by sampled pass rate
train_data: runs/tiny-cpu/states
eval_states: runs/tiny-cpu/states
eval_n: 2000
prompt_pool: 2000
prompt_source: near_threshold
prompt_spec_fraction: 0.6
prompt_pool_unit_share: 0.5
# 15 % of the spec-range prompts have a temperature one integer digit off a threshold (14.1 against 109.7)
prompt_shift_fraction: 0.15
eval_families: [like_training, hot_setpoints, negative_setpoints, narrow_bands, wide_bands, unit_F, unseen_units,
                hot_readings, cold_readings, past_limits]
eval_family_n: 500
pass_rate_filter: true
pass_rate_samples: 2
pass_rate_temperature: 1.0
pass_rate_max: 0.99
min_prompts: 128
# Rewards (names from rulealign.rewards.REWARD_REGISTRY; scores are data)
reward_funcs: [action, format]
reward_weights: [1.0, 0.1]
reward_table:
  correct: 1.0
  latch_early_exit: -0.5
  polarity_inversion: -0.75
  invalid: -1.0
  other: 0.0
# Trainer
output_dir: runs/tiny-cpu/grpo
use_cpu: true
bf16: false
activation_checkpointing: false
num_generations: 8
per_device_train_batch_size: 64
generation_batch_size: 64
max_completion_length: 128
temperature: 1.0
learning_rate: 1.0e-5
lr_scheduler_type: constant_with_warmup
warmup_steps: 10
beta: 0.0
# 40 steps (~2.4 passes over the filtered prompts): more steps left the held-out accuracy where SFT put it
max_steps: 40
logging_steps: 10
log_completions: false
save_strategy: steps
save_steps: 20
save_total_limit: 1
report_to: none
seed: 42
