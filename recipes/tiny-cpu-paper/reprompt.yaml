# Stage 7: distil the Reprompt Agent (a separate tiny model, initialised from the SFT action agent).
model_name_or_path: runs/tiny-cpu-paper/sft
dtype: float32
hints: runs/tiny-cpu-paper/hints
profile: runs/tiny-cpu-paper/profile
action_model: runs/tiny-cpu-paper/refresh
compare_n: 400
n_max: 3
retry_temperatures: [0.0, 1.0]   # every arm once greedy, once sampled
output_dir: runs/tiny-cpu-paper/reprompt
use_cpu: true
bf16: false
activation_checkpointing: false
max_length: 384
per_device_train_batch_size: 32
learning_rate: 1.0e-3
lr_scheduler_type: cosine
warmup_steps: 20
# ~1,300 STaR-kept hints here (the demo: ~60): 280 steps fix more of protocol (i)'s wrong first answers than 140
max_steps: 280
logging_steps: 20
save_strategy: steps
save_steps: 140
save_total_limit: 1
report_to: none
seed: 42
