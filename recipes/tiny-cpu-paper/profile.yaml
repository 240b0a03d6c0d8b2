# Stage 5: failures of the GRPO action agent (hard closed loop + near-threshold states, greedy and sampled).
model: runs/tiny-cpu-paper/refresh
out: runs/tiny-cpu-paper/profile
seed: 7
episodes: 20
steps: 150
threshold_states: 2000
sample_passes: 2
temperature: 1.0
heldout_states: 2000
target_failures: 5000
batch_size: 500
