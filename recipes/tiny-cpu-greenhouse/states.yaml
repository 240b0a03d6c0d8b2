# Stage 1: states of the greenhouse table: 30 % from expert rollouts of its plant, the rest over every declared range.
rules: greenhouse
out: runs/tiny-cpu-greenhouse/states
n: 80000
n_test: 2000
seed: 7
trajectory_fraction: 0.3
# of the sampled rows, 20 % draw each reading anywhere in its declared range (H 10-15 % is rare near thresholds)
far_fraction: 0.2
# and 5 % sit at an end of a reading's range (100.0 has a digit more than 99.9)
end_fraction: 0.05
# and 5 % have a reading one integer digit off a threshold (8.7 against 29.7: digit pairs across sizes)
shift_fraction: 0.05
# each param at an end of its range 30 % of the time: a low setpoint with a wide band and gap puts the frost limit
# just below 0 (the sign pair `+-`), rare in a uniform draw
param_end_fraction: 0.3
