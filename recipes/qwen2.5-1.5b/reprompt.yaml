# Stage 7: distil the Reprompt Agent: Qwen2.5-1.5B-Instruct with LoRA on the kept Wait... hints.
model_name_or_path: Qwen/Qwen2.5-1.5B-Instruct
dtype: bfloat16
use_peft: true
lora_r: 16
lora_alpha: 32
hints: runs/qwen2.5-1.5b/hints
profile: runs/qwen2.5-1.5b/profile
action_model: runs/qwen2.5-1.5b/grpo
compare_n: 400
n_max: 3
retry_temperatures: [0.0, 1.0]   # every arm once greedy, once sampled
output_dir: runs/qwen2.5-1.5b/reprompt
bf16: true
max_length: 2048
per_device_train_batch_size: 8
learning_rate: 1.0e-4
lr_scheduler_type: cosine
warmup_steps: 20
max_steps: 200
logging_steps: 20
save_strategy: steps
save_steps: 100
save_total_limit: 1
report_to: none
seed: 42
