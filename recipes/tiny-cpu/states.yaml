# Stage 1: rule-labelled states (train + held-out test from disjoint seed streams).
out: runs/tiny-cpu/states
n: 100000
n_test: 2000
seed: 7
prompt_style: compact
scenario_kinds: [paper, feasible, hard]
# the supported spec range (docs/method.md §2): 75 % of rows draw setpoint, band, margin and temperature over it
spec_fraction: 0.75
# 70 % of rows carry a unit symbol from the training pool (1-3 letters, never F), the rest Q
pool_unit_share: 0.7
# of those, 20 % draw the temperature anywhere in the declared T range (-100-250 degC), so both ends are trained
far_fraction: 0.2
# 10 % of them get a temperature one integer digit off a threshold (14.1 against 109.7: the digit pairs' alignment
# across sizes), and setpoints are drawn with 1, 2 and 3 integer digits a third each (100-120 degC is 13 % uniform)
shift_fraction: 0.1
digit_strata: true
