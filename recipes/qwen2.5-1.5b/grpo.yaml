# GRPO of the SFT checkpoint with the docs/method.md §4 reward table (G = 8), vLLM generation when installed.
model_name_or_path: runs/qwen2.5-1.5b/sft
dtype: bfloat16
attn_implementation: sdpa
use_peft: false
train_data: runs/qwen2.5-1.5b/states
eval_states: runs/qwen2.5-1.5b/states
eval_n: 2000
# the recipe's one prompt style: held-out scoring and fresh GRPO prompts use it too
prompt_style: full
eval_batch_size: 128
max_new_tokens: 512
prompt_pool: 20000
pass_rate_filter: true
pass_rate_samples: 4
pass_rate_temperature: 1.0
min_prompts: 2000
reward_funcs: [action, format]
reward_weights: [1.0, 0.1]
reward_table:
  correct: 1.0
  latch_early_exit: -0.5
  polarity_inversion: -0.75
  invalid: -1.0
  other: 0.0
output_dir: runs/qwen2.5-1.5b/grpo
bf16: true
num_generations: 8
per_device_train_batch_size: 16
gradient_accumulation_steps: 4
max_completion_length: 512
temperature: 1.0
learning_rate: 1.0e-6
lr_scheduler_type: cosine
warmup_ratio: 0.03
beta: 0.04
max_steps: 1000
use_vllm: false          # true with the vllm extra; vllm_mode: colocate on one node
vllm_mode: colocate
logging_steps: 5
log_completions: true
save_strategy: steps
save_steps: 100
save_total_limit: 2
report_to: wandb
seed: 42
