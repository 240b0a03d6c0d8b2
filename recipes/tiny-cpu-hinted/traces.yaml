# Stage 2: rule-teacher traces (digit-pair reasoning for a model trained from scratch).
states: runs/tiny-cpu-hinted/states
out: runs/tiny-cpu-hinted/traces
n: 60000
teacher: rule
reasoning_style: digits
seed: 7
hinted_fraction: 0.25
