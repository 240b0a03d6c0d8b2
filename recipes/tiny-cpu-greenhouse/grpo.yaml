# Stage 4: GRPO with the greenhouse table's reward cases, on prompts near its thresholds the SFT agent is unsure of.
rules: greenhouse
model_name_or_path: runs/tiny-cpu-greenhouse/sft
dtype: float32
train_data: runs/tiny-cpu-greenhouse/states
eval_states: runs/tiny-cpu-greenhouse/states
eval_n: 1000
eval_families: [sampled, T_low_end, T_high_end, H_low_end, H_high_end, T_set_low, T_set_high, T_band_low,
                T_band_high, frost_gap_low, frost_gap_high, H_low_low, H_low_high, H_high_low, H_high_high, past_limits]
eval_family_n: 500
# the pass-rate filter samples each prompt twice: 2,000 found 43 unsure in ~60 s
prompt_pool: 1200
prompt_source: near_threshold
# the pool draws the range ends and digit boundaries the states stage drew, so GRPO keeps them
prompt_state_draws: true
pass_rate_filter: true
pass_rate_samples: 2
pass_rate_temperature: 1.0
pass_rate_max: 0.99
min_prompts: 128
reward_funcs: [action, format]
reward_weights: [1.0, 0.1]
output_dir: runs/tiny-cpu-greenhouse/grpo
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
max_steps: 30
logging_steps: 10
log_completions: false
save_strategy: steps
save_steps: 15
save_total_limit: 1
report_to: none
seed: 42
