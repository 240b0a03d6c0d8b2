# `rulealign run recipes/tiny-cpu`: every stage, in order, on a 2-core CPU.
out: runs/tiny-cpu
report: runs/tiny-cpu/report
stages:
  - {name: states,   kind: states,   config: states.yaml,   output: runs/tiny-cpu/states}
  - {name: traces,   kind: traces,   config: traces.yaml,   output: runs/tiny-cpu/traces}
  - {name: sft,      kind: sft,      config: sft.yaml,      output: runs/tiny-cpu/sft}
  - {name: grpo,     kind: grpo,     config: grpo.yaml,     output: runs/tiny-cpu/grpo}
  - {name: profile,  kind: profile,  config: profile.yaml,  output: runs/tiny-cpu/profile}
  - {name: hints,    kind: hints,    config: hints.yaml,    output: runs/tiny-cpu/hints}
  - {name: reprompt, kind: reprompt, config: reprompt.yaml, output: runs/tiny-cpu/reprompt}
  - {name: eval,     kind: eval,     config: eval.yaml,     output: runs/tiny-cpu/eval}
  - {name: report,   kind: report,   config: report.yaml,   output: runs/tiny-cpu/report}
