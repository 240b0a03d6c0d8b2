# The tiny-cpu recipe with 25 % extra SFT rows whose prompt carries a rule-teacher Wait... hint
# (traces.hinted_fraction). NOT the paper setting (zero-shot correction): reported separately.
# The action agent is the SFT checkpoint (no GRPO stage), stopped at a warm-up length (260 steps, ~96 %
# held-out) so that it makes greedy errors for the reprompt agents to correct.
# `rulealign run recipes/tiny-cpu-hinted`
out: runs/tiny-cpu-hinted
report: runs/tiny-cpu-hinted/report
stages:
  - {name: states,   kind: states,   config: states.yaml,   output: runs/tiny-cpu-hinted/states}
  - {name: traces,   kind: traces,   config: traces.yaml,   output: runs/tiny-cpu-hinted/traces}
  - {name: sft,      kind: sft,      config: sft.yaml,      output: runs/tiny-cpu-hinted/sft}
  - {name: profile,  kind: profile,  config: profile.yaml,  output: runs/tiny-cpu-hinted/profile}
  - {name: hints,    kind: hints,    config: hints.yaml,    output: runs/tiny-cpu-hinted/hints}
  - {name: reprompt, kind: reprompt, config: reprompt.yaml, output: runs/tiny-cpu-hinted/reprompt}
  - {name: eval,     kind: eval,     config: eval.yaml,     output: runs/tiny-cpu-hinted/eval}
  - {name: report,   kind: report,   config: report.yaml,   output: runs/tiny-cpu-hinted/report}
