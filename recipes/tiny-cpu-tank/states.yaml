# Stage 1: states of the tank table: 30 % from expert rollouts of its plant, the rest over every declared range.
rules: tank
out: runs/tiny-cpu-tank/states
n: 80000
n_test: 2000
seed: 7
trajectory_fraction: 0.3
# of the sampled rows, 10 % draw the level anywhere in 0-100 %
far_fraction: 0.1
# and 5 % sit at an end of a reading's range (100.0 has a digit more than 99.9)
end_fraction: 0.05
# and 5 % have a reading one integer digit off a threshold (8.7 against 29.7: digit pairs across sizes)
shift_fraction: 0.05
# half the states near L_reset carry ALARM, the one previous action under which the latch reads L against it
prev_gate_fraction: 0.5
