# Stage 1: states of the greenhouse table: 30 % from expert rollouts of its plant, the rest over every declared range.
rules: greenhouse
out: runs/tiny-cpu-greenhouse/states
n: 80000
n_test: 2000
seed: 7
trajectory_fraction: 0.3
# of the sampled rows, 10 % draw each reading anywhere in its declared range
far_fraction: 0.1
# and 5 % sit at an end of a reading's range (100.0 has a digit more than 99.9)
end_fraction: 0.05
