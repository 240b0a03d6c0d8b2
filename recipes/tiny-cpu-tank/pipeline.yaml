# `rulealign run recipes/tiny-cpu-tank`: the tank table (rules/tank.yaml) from states to report, on a 2-core CPU.
out: runs/tiny-cpu-tank
report: runs/tiny-cpu-tank/report
stages:
  - {name: states, kind: states, config: states.yaml, output: runs/tiny-cpu-tank/states}
  - {name: traces, kind: traces, config: traces.yaml, output: runs/tiny-cpu-tank/traces}
  - {name: sft,    kind: sft,    config: sft.yaml,    output: runs/tiny-cpu-tank/sft}
  - {name: grpo,   kind: grpo,   config: grpo.yaml,   output: runs/tiny-cpu-tank/grpo}
  - {name: eval,   kind: eval,   config: eval.yaml,   output: runs/tiny-cpu-tank/eval}
  - {name: report, kind: report, config: report.yaml, output: runs/tiny-cpu-tank/report}
