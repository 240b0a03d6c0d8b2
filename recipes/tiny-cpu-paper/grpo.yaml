# GRPO of the paper-budget warm-up with the docs/method.md §4 reward table, its right answers verified (CPU): rounds
# of expert iteration inside GRPO (docs/method.md §4, sessions 23-27). Each round of 150 steps: a frozen copy of the
# policy (refreshed at the round's start) writes each of its 2,000 fresh prompts' group once (its greedy answer + one
# sample at T 0.5), and the 150 steps train ~10 passes over them with the table's term and an SFT term on the
# completions that are the rules' own trace; the optimizer starts anew each round, as the separate runs that cut the
# warm-up's error by 53 % did (sessions 25-26, fifteen rounds one by one).
# Model
model_name_or_path: runs/tiny-cpu-paper/sft
dtype: float32
# Data: the states of the grpo_states stage (drawn over the supported spec range like the warm-up's, another seed,
# no teacher): a fresh block of prompt_pool of them each round
train_data: runs/tiny-cpu-paper/grpo-states
prompt_source: train_data
prompt_pool: 2000
sampler_fresh_pool: true
eval_states: runs/tiny-cpu-paper/states
eval_n: 2000
eval_families: [like_training, hot_setpoints, negative_setpoints, narrow_bands, wide_bands, unit_F, unseen_units]
eval_family_n: 500
pass_rate_filter: false
# no hinted prompts: with them the rounds gained about half as much (session 26: RW 1,122 errors after two rounds
# against 1,087 without); the hint reading they let fade is restored by the refresh stage after this one
hinted_prompt_share: 0.0
# Rewards (names from rulealign.rewards.REWARD_REGISTRY; scores are data). action_verified: the table, with a right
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
verified_bonus: 1.0
# the letter vectors dealt anew every step, as in the warm-up's SFT (session 21: on the one saved deal the states
# like training lost 6 points)
symbol_shuffle: true
# Rounds: the lagged sampler (sampler_refresh_steps), each group written once a round (sampler_reuse), the greedy
# answer first, the clip against the sampler's own probabilities (sampler_ratio)
sampler_refresh_steps: 150
sampler_reuse: true
sampler_greedy_first: true
sampler_ratio: true
round_fresh_optimizer: true
# the same gradient for less compute: zero-advantage rows skipped, a prompt's identical completions trained once
# (benchmarks/grpo_merge.py: 2.0x on the loss and backward)
skip_zero_advantage: true
merge_identical: true
# loss_buckets (the loss's rows in length-sorted batches, each cut to its own longest row: the same gradient up to
# rounding, 1.27x faster loss + backward, benchmarks/grpo_merge.py) stays 1. Session 31's fresh-clone run with 4:
# GRPO the same (held-out -63.3 %, 485 errors over the 5,500 against session 28's 475) in ~20 % fewer minutes, but
# the refreshed agent's protocol (i) first attempt 96.98 % (session 28: 99.59 %) and the distilled agent 61.3 % of
# its 501 wrong first answers: protocol (i) hangs on a few stuck closed-loop states (one miscopied digit at T 9.1
# repeated 127 steps), so rounding alone moves its bars (README, Not yet done). The recipe keeps the one setting
# whose full run met them. verified_keep stays 1 (session 30: 0.33 removed fewer errors, -46.9 % over the 5,500)
loss_buckets: 1
verified_keep: 1.0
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
# 15 rounds (30,000 prompts: the grpo_states stage's); the rate restarts at each round's start and anneals to 0 by
# its end. Session 27, from the warm-up: three such rounds in one run 1,065 errors over the 5,500 held-out and family
# states (-7.9 %), three separate runs 1,022 (-11.6 %); fifteen rounds one by one (sessions 24-26) -53.2 %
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
