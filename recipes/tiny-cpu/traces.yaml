# Stage 2: rule-teacher traces (digit-pair reasoning for a model trained from scratch).
states: runs/tiny-cpu/states
out: runs/tiny-cpu/traces
n: 60000
teacher: rule
reasoning_style: digits
seed: 7
