# Stage 8 (hinted variant): protocol (i) for the hint-trained SFT action agent, HRBC beside, and the
# reprompt comparison on its wrong first answers.
out: runs/tiny-cpu-hinted/eval
controllers: [hrbc, runs/tiny-cpu-hinted/sft]
protocols: [closed_loop]
episodes: 30
steps: 500
feasible: true
starts_steps: 0
remap_steps: 200
benchmark_states: 1500
seed: 7
n_max: 3
reprompt: runs/tiny-cpu-hinted/reprompt
retry_temperature: 0.0   # greedy retries: with hints they fix the most (README: hint-trained variant)
# protocol (i)'s wrong first answers replayed with each reprompt agent, greedy and sampled retries
reprompt_compare: [runs/tiny-cpu-hinted/reprompt, rule, empty]
reprompt_compare_temperatures: [0.0, 1.0]
remap_unit: F
remap_validators: [none, twin]
batch_size: 512
