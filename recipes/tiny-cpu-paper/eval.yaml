# Stage 8: the three protocols for the action agent (GRPO, then the hint refresh); the SFT checkpoint on the benchmark
# (base vs trained); HRBC beside as the reference of every in-range rate.
out: runs/tiny-cpu-paper/eval
# the stage ablation (report.yaml): the untrained model on the families, the SFT warm-up, GRPO and the refreshed agent
# on protocol (i)
controllers: [hrbc, runs/tiny-cpu-paper/refresh, "runs/tiny-cpu-paper/grpo@closed_loop,generalization",
              "runs/tiny-cpu-paper/sft@closed_loop,benchmark,generalization",
              "runs/tiny-cpu-paper/tiny-model@generalization"]
protocols: [closed_loop, benchmark, remap, generalization]
episodes: 30
steps: 500
feasible: true
starts_steps: 150
remap_steps: 150
benchmark_states: 1500
seed: 7
n_max: 3
reprompt: runs/tiny-cpu-paper/reprompt
# greedy retries: the agent reads hints (traces.hinted_fraction); sampling adds errors to hinted retries; the
# reprompt comparison below runs both decodings
retry_temperature: 0.0
# protocol (i)'s wrong first answers replayed with each reprompt agent, greedy and sampled retries
reprompt_compare: [runs/tiny-cpu-paper/reprompt, rule, empty]
reprompt_compare_temperatures: [0.0, 1.0]
# replayed for the shipped (refreshed) agent only: the ablation's reprompt rows are its (add grpo or sft to see theirs)
reprompt_compare_controllers: [refresh]
remap_unit: F
remap_validators: [none, twin]   # protocol (iii) with no validator and with the digital twin
batch_size: 512
# protocol (i), the starts and protocol (iii) advance in one lockstep pool (faster, the same metrics)
lockstep_pool: true
# states per generalization family: the SFT and GRPO stages scored the same 500 (their saved decisions are reused)
family_n: 500
