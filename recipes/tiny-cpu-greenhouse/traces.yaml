# Stage 2: the rule teacher's digits traces; 10 % extra rows carry a Wait... hint (the closed loop's retries).
rules: greenhouse
states: runs/tiny-cpu-greenhouse/states
out: runs/tiny-cpu-greenhouse/traces
n: 60000
teacher: rule
reasoning_style: digits
seed: 7
hinted_fraction: 0.1
