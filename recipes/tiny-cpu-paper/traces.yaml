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
# a hinted row's completion is `Wait <the hint's rule>`, then the answer (docs/method.md §5). Session 17, the same
# 5,000 rows and 625 steps, each warm-up's own held-out wrong answers replayed with rule-teacher hints: `same` (the
# unhinted completion) 85.40 % held-out, hints fix 37.3 % greedily against 41.1 % for a plain sampled retry;
# `follow` 93.10 % held-out, hints fix 59.4 % against 29.7 % (with the marker `hint`, its distilled agent: 93.2 %)
# (README). The recipe with it, session 18: the distilled Reprompt Agent fixes 77.3 % of the GRPO agent's protocol (i)
# wrong first answers (session 14, `same`: 41 %), Acc after reprompting 98.23 % (96.23 %)
hinted_completion: follow
