# Stage 5: the closed loop (Algorithm 1 on the greenhouse plant, HRBC beside it) and the held-out families.
rules: greenhouse
out: runs/tiny-cpu-greenhouse/eval
controllers: [hrbc, runs/tiny-cpu-greenhouse/grpo, "runs/tiny-cpu-greenhouse/sft@generalization"]
protocols: [closed_loop, generalization]
# 50 starts of 100 steps, 5,000 decisions: 35 of 40 HRBC starts reached the bands within 31 steps (4 never can)
episodes: 50
steps: 100
seed: 7
n_max: 3
# retries carry the rule teacher's hint and are sampled: a greedy retry repeats a near-threshold miscopy
retry_temperature: 1.0
family_n: 500
batch_size: 512
