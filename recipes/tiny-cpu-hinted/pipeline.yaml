# The tiny-cpu recipe with 25 % extra SFT rows whose prompt carries a rule-teacher Wait... hint
# (traces.hinted_fraction). NOT the paper setting (zero-shot correction): reported separately.
# Here the action agent of the hint stages is the SFT checkpoint (run with --only states traces sft profile hints reprompt).
# `rulealign run recipes/tiny-cpu-hinted`
name: tiny-cpu-hinted
out: runs/tiny-cpu-hinted
report: runs/tiny-cpu-hinted/report
main_controller: grpo
stages:
  - {name: states,   kind: states,   config: states.yaml,   output: runs/tiny-cpu-hinted/states}
  - {name: traces,   kind: traces,   config: traces.yaml,   output: runs/tiny-cpu-hinted/traces}
  - {name: sft,      kind: sft,      config: sft.yaml,      output: runs/tiny-cpu-hinted/sft}
  - {name: grpo,     kind: grpo,     config: grpo.yaml,     output: runs/tiny-cpu-hinted/grpo}
  - {name: profile,  kind: profile,  config: profile.yaml,  output: runs/tiny-cpu-hinted/profile}
  - {name: hints,    kind: hints,    config: hints.yaml,    output: runs/tiny-cpu-hinted/hints}
  - {name: reprompt, kind: reprompt, config: reprompt.yaml, output: runs/tiny-cpu-hinted/reprompt}
  - {name: eval,     kind: eval,     config: eval.yaml,     output: runs/tiny-cpu-hinted/eval}
  - {name: report,   kind: report,   config: report.yaml,   output: runs/tiny-cpu-hinted/report}
