# Stage 5: failures of the GRPO action agent (hard closed loop + near-threshold states, greedy and sampled).
model: runs/qwen2.5-1.5b/grpo
out: runs/qwen2.5-1.5b/profile
seed: 7
episodes: 20
steps: 150
threshold_states: 4000
sample_passes: 2
temperature: 1.0
heldout_states: 4000
target_failures: 5000
batch_size: 256
max_new_tokens: 512
prompt_style: full
