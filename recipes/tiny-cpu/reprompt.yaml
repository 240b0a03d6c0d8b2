# Stage 7: distil the Reprompt Agent (a separate tiny model, initialised from the SFT action agent).
model_name_or_path: runs/tiny-cpu/sft
dtype: float32
hints: runs/tiny-cpu/hints
profile: runs/tiny-cpu/profile
action_model: runs/tiny-cpu/grpo
compare_n: 400
n_max: 3
retry_temperatures: [0.0, 1.0]   # every arm once greedy, once sampled
output_dir: runs/tiny-cpu/reprompt
use_cpu: true
bf16: false
activation_checkpointing: false
max_length: 384
per_device_train_batch_size: 32
learning_rate: 1.0e-3
lr_scheduler_type: cosine
warmup_steps: 20
# the loss flattens by step 120-140 on the demo's ~60 kept hints (recipes/tiny-cpu-paper: the same)
max_steps: 140
logging_steps: 20
save_strategy: steps
save_steps: 70
save_total_limit: 1
report_to: none
seed: 42
