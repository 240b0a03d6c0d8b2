# Stage 3: SFT of a tiny Qwen2 model built for this table's text.
rules: greenhouse
model_name_or_path: runs/tiny-cpu-greenhouse/tiny-model
build_tiny_model: true
tiny_hidden_size: 128
tiny_layers: 4
tiny_intermediate_size: 256
dtype: float32
train_data: runs/tiny-cpu-greenhouse/traces
eval_states: runs/tiny-cpu-greenhouse/states
eval_n: 1000
eval_families: [sampled, T_low_end, T_high_end, H_low_end, H_high_end, T_set_low, T_set_high, T_band_low,
                T_band_high, frost_gap_low, frost_gap_high, H_low_low, H_low_high, H_high_low, H_high_high, past_limits]
eval_family_n: 500
output_dir: runs/tiny-cpu-greenhouse/sft
use_cpu: true
bf16: false
activation_checkpointing: false
max_length: 256
# 64 rows a step in micro-batches of 8 rows of like length (less padding than 16: ~8 % faster on 2 cores)
per_device_train_batch_size: 8
gradient_accumulation_steps: 8
train_sampling_strategy: batch_rebalance
learning_rate: 2.0e-3
lr_scheduler_type: cosine
warmup_steps: 100
weight_decay: 0.01
max_steps: 1200
logging_steps: 25
save_strategy: steps
save_steps: 300
save_total_limit: 1
report_to: none
seed: 42
dataloader_num_workers: 0
torch_compile: false
dataset_num_proc: 2
