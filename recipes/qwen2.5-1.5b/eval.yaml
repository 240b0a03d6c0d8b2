# Stage 8: the three protocols for the GRPO action agent; the SFT checkpoint on the benchmark
# (base vs trained); HRBC beside as the reference of every in-range rate.
out: runs/qwen2.5-1.5b/eval
controllers: [hrbc, runs/qwen2.5-1.5b/grpo, "runs/qwen2.5-1.5b/sft@benchmark"]
protocols: [closed_loop, benchmark, remap, tclab]
episodes: 30
steps: 500
feasible: true
starts_steps: 150
remap_steps: 150
benchmark_states: 1500
seed: 7
n_max: 3
reprompt: runs/qwen2.5-1.5b/reprompt
retry_temperature: 1.0
# protocol (i)'s wrong first answers replayed with each reprompt agent, greedy and sampled retries
reprompt_compare: [runs/qwen2.5-1.5b/reprompt, rule, empty]
reprompt_compare_temperatures: [0.0, 1.0]
remap_unit: F
remap_validators: [none]   # add twin for the digital-twin run (slow on CPU: ~3 attempts per step in re-mapping)
batch_size: 128
max_new_tokens: 512
prompt_style: full
