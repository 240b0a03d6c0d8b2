# Stage 8: the three protocols for the GRPO action agent; the SFT checkpoint on the benchmark
# (base vs trained); HRBC beside as the reference of every in-range rate.
out: runs/tiny-cpu/eval
controllers: [hrbc, runs/tiny-cpu/grpo, "runs/tiny-cpu/sft@benchmark,generalization"]
protocols: [closed_loop, benchmark, remap, generalization, tclab]
episodes: 30
steps: 500
feasible: true
starts_steps: 150
remap_steps: 150
benchmark_states: 1500
seed: 7
n_max: 3
reprompt: runs/tiny-cpu/reprompt
# greedy retries: the agent reads hints (traces.hinted_fraction), and sampling only added errors to hinted retries
# (recipes/tiny-cpu-hinted, README); the reprompt comparison below runs both decodings
retry_temperature: 0.0
# protocol (i)'s wrong first answers replayed with each reprompt agent, greedy and sampled retries
reprompt_compare: [runs/tiny-cpu/reprompt, rule, empty]
reprompt_compare_temperatures: [0.0, 1.0]
remap_unit: F
remap_validators: [none, twin]   # protocol (iii) with no validator and with the digital twin
batch_size: 512
# states per generalization family: the SFT and GRPO stages scored the same 500 (their saved decisions are reused)
family_n: 500
# tclab: protocol (i) on the Temperature Control Lab's digital twin (10 cold starts x 360 steps of 5 s = 30 min of
# lab time each, setpoints U[30, 55]), the agent beside HRBC on the same scenarios and sensor noise
tclab_episodes: 10
tclab_steps: 360
# protocol (i), the starts, the TCLab twin and protocol (iii) advance in one pool: bigger batches, fewer generate
# calls, every metric identical (latency per step is then the pooled call's)
lockstep_pool: true
