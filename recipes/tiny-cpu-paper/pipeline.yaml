# `rulealign run recipes/tiny-cpu-paper`: the paper's budget on a 2-core CPU. At most 5,000 teacher traces in all
# (4,500 + 500 hinted rows), SFT on them as a warm-up, then GRPO with the reward table on states drawn freely over
# the supported spec range (no teacher), then profile -> hints -> STaR -> the distilled Reprompt Agent.
out: runs/tiny-cpu-paper
report: runs/tiny-cpu-paper/report
stages:
  - {name: states,   kind: states,   config: states.yaml,   output: runs/tiny-cpu-paper/states}
  - {name: traces,   kind: traces,   config: traces.yaml,   output: runs/tiny-cpu-paper/traces}
  - {name: sft,      kind: sft,      config: sft.yaml,      output: runs/tiny-cpu-paper/sft}
  - {name: grpo,     kind: grpo,     config: grpo.yaml,     output: runs/tiny-cpu-paper/grpo}
  - {name: profile,  kind: profile,  config: profile.yaml,  output: runs/tiny-cpu-paper/profile}
  - {name: hints,    kind: hints,    config: hints.yaml,    output: runs/tiny-cpu-paper/hints}
  - {name: reprompt, kind: reprompt, config: reprompt.yaml, output: runs/tiny-cpu-paper/reprompt}
  - {name: eval,     kind: eval,     config: eval.yaml,     output: runs/tiny-cpu-paper/eval}
  - {name: report,   kind: report,   config: report.yaml,   output: runs/tiny-cpu-paper/report}
