# SFT warm-up of a tiny Qwen2 model from scratch on CPU (the embedded default).
# Model
model_name_or_path: runs/tiny-cpu/tiny-model
build_tiny_model: true
tiny_hidden_size: 128
tiny_layers: 4
# MLP width 256 (751 k parameters): as accurate as 512 on the demo's data with ~15 % less SFT time (docs/method.md §8)
tiny_intermediate_size: 256
dtype: float32
# Data
train_data: runs/tiny-cpu/traces
eval_states: runs/tiny-cpu/states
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
# 600 steps of unit-copy drills (short synthetic rows) before the traces: copying a symbol is learned first; 300
# were not enough on every host (an unseen unit's letter doubled, docs/history.md)
copy_warmup_steps: 600
# half the drill rows copy the unit from the prompt's `unit=` field into the answer after a rule line (`yes
# safety_low` -> `+2HaW`): the shipped agent's unparsable answers were such copies (HaW -> HaH, rU -> rUU)
copy_warmup_rule_share: 0.5
# Trainer
output_dir: runs/tiny-cpu/sft
use_cpu: true
bf16: false
activation_checkpointing: false
max_length: 256
# 64 traces a step, cut by length into 4 micro-batches (transformers' BatchRebalanceSampler): the step one batch
# of the same rows takes, with less padding (docs/method.md §8)
per_device_train_batch_size: 16
gradient_accumulation_steps: 4
train_sampling_strategy: batch_rebalance
learning_rate: 2.0e-3
lr_scheduler_type: cosine
warmup_steps: 100
weight_decay: 0.01
# 1,000 trace steps: as accurate as 1,200 on the held-out families, ~2 min less (docs/history.md)
max_steps: 1000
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
# tokenize the 66,000 trace rows in two processes
dataset_num_proc: 2
