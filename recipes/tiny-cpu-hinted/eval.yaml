# Stage 8: the three protocols for the GRPO action agent; the SFT checkpoint on the benchmark
# (base vs trained); HRBC beside as the reference of every in-range rate.
out: runs/tiny-cpu-hinted/eval
controllers: [hrbc, runs/tiny-cpu-hinted/grpo]
protocols: [closed_loop, benchmark]
episodes: 30
steps: 500
feasible: true
starts_steps: 0
remap_steps: 200
benchmark_states: 1500
seed: 7
n_max: 3
reprompt: runs/tiny-cpu-hinted/reprompt
retry_temperature: 1.0
remap_unit: F
remap_validators: [none, twin]
batch_size: 512
