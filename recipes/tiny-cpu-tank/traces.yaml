# Stage 2: the rule teacher's digits traces; 10 % extra rows carry a Wait... hint (the closed loop's retries).
rules: tank
states: runs/tiny-cpu-tank/states
out: runs/tiny-cpu-tank/traces
n: 60000
teacher: rule
reasoning_style: digits
seed: 7
hinted_fraction: 0.1
