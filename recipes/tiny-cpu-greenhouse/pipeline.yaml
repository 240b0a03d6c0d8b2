# `rulealign run recipes/tiny-cpu-greenhouse`: the greenhouse table from states to report, on a 2-core CPU.
out: runs/tiny-cpu-greenhouse
report: runs/tiny-cpu-greenhouse/report
stages:
  - {name: states, kind: states, config: states.yaml, output: runs/tiny-cpu-greenhouse/states}
  - {name: traces, kind: traces, config: traces.yaml, output: runs/tiny-cpu-greenhouse/traces}
  - {name: sft,    kind: sft,    config: sft.yaml,    output: runs/tiny-cpu-greenhouse/sft}
  - {name: grpo,   kind: grpo,   config: grpo.yaml,   output: runs/tiny-cpu-greenhouse/grpo}
  - {name: eval,   kind: eval,   config: eval.yaml,   output: runs/tiny-cpu-greenhouse/eval}
  - {name: report, kind: report, config: report.yaml, output: runs/tiny-cpu-greenhouse/report}
