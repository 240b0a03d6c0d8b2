# Stage 5: the closed loop (Algorithm 1 on the greenhouse plant, HRBC beside it) and the held-out families.
rules: greenhouse
out: runs/tiny-cpu-greenhouse/eval
controllers: [hrbc, runs/tiny-cpu-greenhouse/grpo, "runs/tiny-cpu-greenhouse/sft@generalization"]
protocols: [closed_loop, generalization]
episodes: 40
steps: 150
seed: 7
n_max: 3
# retries carry the rule teacher's hint and are sampled: a greedy retry repeats a near-threshold miscopy
retry_temperature: 1.0
family_n: 500
batch_size: 512
