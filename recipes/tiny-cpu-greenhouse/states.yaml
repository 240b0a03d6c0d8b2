# Stage 1: states of the greenhouse table: 30 % from expert rollouts of its plant, the rest over every declared range.
rules: greenhouse
out: runs/tiny-cpu-greenhouse/states
n: 80000
n_test: 2000
seed: 7
trajectory_fraction: 0.3
# each reading of a sampled row, at 60 % (default 35 %), on or within 1.0 of one of its thresholds: comparisons
# that run to the tenths pair, where the agent's errors were
near_fraction: 0.6
# of the sampled rows, 10 % draw each reading anywhere in its declared range
far_fraction: 0.1
# 10 % sit at an end of a reading's range (H 100.0 has a digit more than its limits)
end_fraction: 0.1
# and each reading, at 15 %, anywhere in its lowest or highest 15 % (H 10-15 % shares 100.0's leading digits:
# trained less often than 100.0, the agent reads it as 100.0)
reading_end_fraction: 0.15
# each reading, at 5 %, on or near 10.0 (shown, 10.0 shares the end 100.0's leading digits)
digit_boundary_fraction: 0.05
# each param in the lowest or highest 15 % of its range for 15 % of the specs (a frost limit below 0 needs three)
param_end_fraction: 0.15
