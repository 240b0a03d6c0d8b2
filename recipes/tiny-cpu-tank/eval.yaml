# Stage 5: the closed loop (Algorithm 1 on the tank plant, HRBC beside it) and the held-out families.
rules: tank
out: runs/tiny-cpu-tank/eval
controllers: [hrbc, runs/tiny-cpu-tank/grpo, "runs/tiny-cpu-tank/sft@generalization"]
protocols: [closed_loop, generalization]
episodes: 40
steps: 150
seed: 7
n_max: 3
# retries carry the rule teacher's hint and are sampled: a greedy retry repeats a near-threshold miscopy
retry_temperature: 1.0
family_n: 500
batch_size: 512
