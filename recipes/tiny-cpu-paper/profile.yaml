# Stage 5: failures of the GRPO action agent (hard closed loop + near-threshold states, greedy and sampled).
model: runs/tiny-cpu-paper/refresh
out: runs/tiny-cpu-paper/profile
seed: 7
episodes: 20
steps: 150
threshold_states: 2000
# a second block of 2,000 while the failures found are fewer than target_failures (a strong agent leaves few)
max_threshold_states: 4000
sample_passes: 2
temperature: 1.0
heldout_states: 2000
target_failures: 5000
batch_size: 500
