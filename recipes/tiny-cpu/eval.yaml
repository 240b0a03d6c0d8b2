# Stage 8: the three protocols for the SFT and GRPO action agents (HRBC runs beside as the reference).
out: runs/tiny-cpu/eval
controllers: [hrbc, runs/tiny-cpu/grpo, runs/tiny-cpu/sft]
protocols: [closed_loop, benchmark, remap]
episodes: 30
steps: 500
feasible: true
starts_steps: 150
benchmark_states: 1500
seed: 7
n_max: 3
reprompt: runs/tiny-cpu/reprompt
remap_unit: F
remap_validators: [none, twin]
batch_size: 512
