# `rulealign run recipes/tiny-cpu`: every stage, in order, on GPUs (set DEEPSEEK_API_KEY for the teacher, or teacher: rule in traces.yaml).
out: runs/qwen2.5-1.5b
report: runs/qwen2.5-1.5b/report
stages:
  - {name: states,   kind: states,   config: states.yaml,   output: runs/qwen2.5-1.5b/states}
  - {name: traces,   kind: traces,   config: traces.yaml,   output: runs/qwen2.5-1.5b/traces}
  - {name: sft,      kind: sft,      config: sft.yaml,      output: runs/qwen2.5-1.5b/sft}
  - {name: grpo,     kind: grpo,     config: grpo.yaml,     output: runs/qwen2.5-1.5b/grpo}
  - {name: profile,  kind: profile,  config: profile.yaml,  output: runs/qwen2.5-1.5b/profile}
  - {name: hints,    kind: hints,    config: hints.yaml,    output: runs/qwen2.5-1.5b/hints}
  - {name: reprompt, kind: reprompt, config: reprompt.yaml, output: runs/qwen2.5-1.5b/reprompt}
  - {name: eval,     kind: eval,     config: eval.yaml,     output: runs/qwen2.5-1.5b/eval}
  - {name: report,   kind: report,   config: report.yaml,   output: runs/qwen2.5-1.5b/report}
