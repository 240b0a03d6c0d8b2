# Stage 3: SFT of a tiny Qwen2 model built for this table's text.
rules: tank
model_name_or_path: runs/tiny-cpu-tank/tiny-model
build_tiny_model: true
tiny_hidden_size: 128
tiny_layers: 4
tiny_intermediate_size: 256
dtype: float32
train_data: runs/tiny-cpu-tank/traces
eval_states: runs/tiny-cpu-tank/states
eval_n: 2000
eval_families: [sampled, L_low_end, L_high_end, L_set_low, L_set_high, band_low, band_high, alarm_gap_low,
                alarm_gap_high, reset_drop_low, reset_drop_high, dry_gap_low, dry_gap_high, past_limits]
eval_family_n: 500
output_dir: runs/tiny-cpu-tank/sft
use_cpu: true
bf16: false
activation_checkpointing: false
max_length: 256
per_device_train_batch_size: 16
gradient_accumulation_steps: 4
train_sampling_strategy: batch_rebalance
learning_rate: 2.0e-3
lr_scheduler_type: cosine
warmup_steps: 100
weight_decay: 0.01
# 1,400 steps: 1,000 left 2 errors in 300 in two families on a second seed (docs/results.md)
max_steps: 1400
logging_steps: 25
save_strategy: steps
save_steps: 300
save_total_limit: 1
report_to: none
seed: 42
dataloader_num_workers: 0
torch_compile: false
dataset_num_proc: 2
