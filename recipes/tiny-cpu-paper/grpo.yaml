# GRPO of the paper-budget warm-up with the reward table, its right answers verified (CPU): fifteen rounds of expert
# iteration inside GRPO (docs/method.md §4.1). Each 150-step round: a frozen copy of the policy writes each of its
# 2,000 fresh prompts' group once (greedy answer + one sample at T 0.5), and the round trains ~10 passes over them with
# the table's term and an SFT term on the completions that are the rules' own trace; the optimizer starts anew.
# Model
model_name_or_path: runs/tiny-cpu-paper/sft
dtype: float32
# Data: the grpo_states stage's states (the supported spec range, another seed, no teacher), a fresh block a round
train_data: runs/tiny-cpu-paper/grpo-states
prompt_source: train_data
prompt_pool: 2000
sampler_fresh_pool: true
eval_states: runs/tiny-cpu-paper/states
eval_n: 2000
eval_families: [like_training, hot_setpoints, negative_setpoints, narrow_bands, wide_bands, unit_F, unseen_units,
                hot_readings, cold_readings, past_limits]
eval_family_n: 500
pass_rate_filter: false
# Rewards (names from rulealign.rewards.REWARD_REGISTRY; scores are data). action_verified: a right answer counts
# only through the rules' own reasoning lines, so GRPO does not reinforce right answers reached by miscopied digits
reward_funcs: [action_verified, format]
reward_weights: [1.0, 0.1]
reward_table:
  correct: 1.0
  latch_early_exit: -0.5
  polarity_inversion: -0.75
  invalid: -1.0
  other: 0.0
verified_bonus: 1.0
# the letter vectors dealt anew every step, as the warm-up's SFT dealt them (the one saved deal loses accuracy)
symbol_shuffle: true
# Rounds: the lagged sampler, each group written once a round, the greedy answer first, the clip against the
# sampler's own probabilities, AdamW anew each round
sampler_refresh_steps: 150
sampler_reuse: true
sampler_greedy_first: true
sampler_ratio: true
round_fresh_optimizer: true
# early stopping: each round's checkpoint scored on 2,000 validation states (the grpo_states stage's test split, drawn
# apart from the judged held-out set); the round with the fewest errors is the stage's model
select_round: true
select_states: runs/tiny-cpu-paper/grpo-states
select_n: 2000
# the same gradient for less compute: zero-advantage rows skipped, a prompt's identical completions trained once
skip_zero_advantage: true
merge_identical: true
# the loss in four parts by completion length, each cut to its own longest row: the same gradient, less padding
loss_buckets: 4
# a verified answer whose every token the sampler already writes at p >= 0.99 leaves the round's loss
skip_confident: 0.01
# Trainer
output_dir: runs/tiny-cpu-paper/grpo
use_cpu: true
bf16: false
activation_checkpointing: false
num_generations: 2
per_device_train_batch_size: 256
generation_batch_size: 256
max_completion_length: 128
temperature: 1.0
generation_kwargs: {temperature: 0.5}
epsilon_high: 100
beta: 0.0
# 15 rounds x 150 steps over the grpo_states stage's 30,000 prompts; the rate restarts each round, annealing to 0
max_steps: 2250
learning_rate: 2.0e-4
lr_scheduler_type: cosine_with_restarts
lr_scheduler_kwargs: {num_cycles: 15}
warmup_steps: 0
weight_decay: 0.01
logging_steps: 10
log_completions: false
save_strategy: steps
save_steps: 150
save_total_limit: 15
report_to: none
seed: 60
