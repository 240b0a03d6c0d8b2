# Stage 1: rule-labelled states (train + held-out test from disjoint seed streams).
out: runs/tiny-cpu-paper/states
n: 20000
n_test: 2000
seed: 7
prompt_style: compact
scenario_kinds: [paper, feasible, hard]
# the supported spec range (docs/method.md §2): 75 % of rows draw setpoint, band, margin and temperature over it
spec_fraction: 0.75
# 70 % of rows carry a unit symbol from the training pool (1-3 letters, never F), the rest Q
pool_unit_share: 0.7
