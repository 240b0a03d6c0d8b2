# SFT warm-up (format alignment) of Qwen2.5-1.5B-Instruct on teacher traces, one or more GPUs.
model_name_or_path: Qwen/Qwen2.5-1.5B-Instruct
dtype: bfloat16
attn_implementation: sdpa
use_peft: false          # true: LoRA (lora_r / lora_alpha / lora_target_modules below)
lora_r: 32
lora_alpha: 64
lora_target_modules: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]
train_data: runs/qwen2.5-1.5b/traces
eval_states: runs/qwen2.5-1.5b/states
eval_n: 2000
# the recipe's one prompt style: held-out scoring and fresh GRPO prompts use it too
prompt_style: full
eval_batch_size: 128
max_new_tokens: 512
output_dir: runs/qwen2.5-1.5b/sft
bf16: true
max_length: 2048
num_train_epochs: 2
per_device_train_batch_size: 8
gradient_accumulation_steps: 2
learning_rate: 1.0e-5
lr_scheduler_type: cosine
warmup_ratio: 0.05
logging_steps: 10
save_strategy: steps
save_steps: 200
save_total_limit: 2
report_to: wandb
seed: 42
