# Stage 2: rule-teacher traces (digit-pair reasoning for a model trained from scratch).
states: runs/tiny-cpu-paper/states
out: runs/tiny-cpu-paper/traces
# the paper's budget: 4,500 traces + 500 hinted rows = 5,000 teacher-written rows in all
n: 4500
teacher: rule
reasoning_style: digits
seed: 7
# 10 % extra rows whose prompt ends with a rule-teacher "Hint: Wait..." hint: the agent keeps its format and reads
# hints when the validator sends it back (protocol iii with the twin, reprompting)
hinted_fraction: 0.1112
# a hinted row's completion is `Wait <the hint's rule>`, then the answer (docs/method.md §5): an agent trained so acts
# on a hint, where one trained on the unhinted completion mostly ignores it (docs/history.md)
hinted_completion: follow
