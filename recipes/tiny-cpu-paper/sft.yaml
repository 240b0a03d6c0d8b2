# SFT warm-up of a tiny Qwen2 model from scratch on CPU, on the paper's budget of 5,000 teacher rows.
# Model
model_name_or_path: runs/tiny-cpu-paper/tiny-model
build_tiny_model: true
tiny_hidden_size: 128
tiny_layers: 4
dtype: float32
# Data
train_data: runs/tiny-cpu-paper/traces
eval_states: runs/tiny-cpu-paper/states
eval_n: 2000
# held-out accuracy per generalization family (data/generalization)
eval_families: [like_training, hot_setpoints, negative_setpoints, narrow_bands, wide_bands, unit_F, unseen_units,
                hot_readings, cold_readings, past_limits]
eval_family_n: 500
# unit symbols as opaque symbols: the letter tokens share fixed random vectors dealt anew every step, so an unseen
# symbol (F) is copied like any other (docs/method.md §8)
symbol_embeddings: shuffled
# std of the fixed letter vectors: 0.05 learned the copy fastest (docs/results.md)
symbol_embedding_std: 0.05
# 600 steps of unit-copy drills (short synthetic rows) before the traces: copying a symbol is learned first
copy_warmup_steps: 600
# Trainer
output_dir: runs/tiny-cpu-paper/sft
use_cpu: true
bf16: false
activation_checkpointing: false
max_length: 256
# 64 rows a step in 4 length-balanced micro-batches (as the demo): more accurate than one batch of 64 (docs/method.md §8)
per_device_train_batch_size: 16
gradient_accumulation_steps: 4
train_sampling_strategy: batch_rebalance
learning_rate: 2.0e-3
lr_scheduler_type: cosine
warmup_steps: 80
weight_decay: 0.01
# the warm-up: ~7.7 passes over the 5,000 rows (64 a step); the budget counts teacher rows, not steps. Far fewer
# steps leave GRPO nothing to align from, far more leave it nothing to align (docs/history.md)
max_steps: 600
curve_every: 200
curve_n: 300
logging_steps: 25
save_strategy: steps
save_steps: 300
save_total_limit: 1
report_to: none
seed: 42
dataloader_num_workers: 0
# eager: compiled steps were faster but ended less accurate on the same data (docs/method.md §8)
torch_compile: false
