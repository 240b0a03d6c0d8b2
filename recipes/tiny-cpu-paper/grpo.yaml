# GRPO of the paper-budget warm-up with the docs/method.md §4 reward table, its right answers verified (CPU).
# Model
model_name_or_path: runs/tiny-cpu-paper/sft
dtype: float32
# Data: fresh near-threshold states over the supported spec range, no teacher, each prompt seen once
# (100 steps x 16 prompts); no pass-rate filter: the filtered runs (only the prompts the warm-up gets wrong or is
# unsure of) made it worse everywhere (sessions 8-12: 52.70-76.35 % from 77.05 %; docs/method.md §8)
train_data: runs/tiny-cpu-paper/states
eval_states: runs/tiny-cpu-paper/states
eval_n: 2000
prompt_pool: 1600
prompt_source: near_threshold
prompt_spec_fraction: 0.75
prompt_pool_unit_share: 0.5
# a fifth of the prompts end with a rule-teacher "Wait..." hint (no API teacher), so GRPO keeps the hint reading the
# warm-up learned (session 8: 300 unhinted GRPO steps took its hinted retries from 93.3 % to 16.9 % fixed)
hinted_prompt_share: 0.2
# as the warm-up's hinted rows (traces.yaml): a hinted prompt's wanted answer is `Wait <rule>`, then the answer, and
# the verified reward wants that answer's reasoning
hinted_completion: follow
eval_families: [like_training, hot_setpoints, negative_setpoints, narrow_bands, wide_bands, unit_F, unseen_units]
eval_family_n: 500
pass_rate_filter: false
# Rewards (names from pipeline.rewards.REWARD_REGISTRY; scores are data). action_verified: the table, with a right
# answer paid only through the rules' own reasoning lines (19.4 % of the warm-up's right answers came after a
# miscopied digit; the action-only table paid them in full and GRPO reinforced the miscopies)
reward_funcs: [action_verified, format]
reward_weights: [1.0, 0.1]
reward_table:
  correct: 1.0
  latch_early_exit: -0.5
  polarity_inversion: -0.75
  invalid: -1.0
  other: 0.0
# Trainer
output_dir: runs/tiny-cpu-paper/grpo
use_cpu: true
bf16: false
activation_checkpointing: false
num_generations: 8
per_device_train_batch_size: 128
generation_batch_size: 128
max_completion_length: 128
temperature: 1.0
# session 13 (AMD host, from the 80.50 % warm-up): this config 81.00 % held-out, every family up 0.4-1.4 points;
# without the hinted share (lr 3e-5) 81.70 %; 32 prompts a step at lr 5e-5 81.60 % in twice the time
learning_rate: 3.0e-5
lr_scheduler_type: constant_with_warmup
warmup_steps: 10
beta: 0.0
max_steps: 100
logging_steps: 10
log_completions: false
save_strategy: steps
save_steps: 50
save_total_limit: 1
report_to: none
seed: 42
