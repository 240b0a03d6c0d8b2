# Stage 1: rule-labelled states (train + held-out test from disjoint seed streams).
out: runs/tiny-cpu/states
n: 100000
n_test: 2000
seed: 7
prompt_style: compact
scenario_kinds: [paper, feasible, hard]
