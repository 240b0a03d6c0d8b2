# `rulealign run recipes/tiny-cpu-paper`: the paper's budget on a 2-core CPU. At most 5,000 teacher traces in all
# (4,500 + 500 hinted rows), SFT on them as a warm-up, then GRPO with the reward table on states drawn freely over
# the supported spec range (no teacher), in rounds, then a hint refresh (SFT on the same 5,000 rows from the GRPO
# agent: no new teacher call), then profile -> hints -> STaR -> the distilled Reprompt Agent.
out: runs/tiny-cpu-paper
report: runs/tiny-cpu-paper/report
stages:
  - {name: states,   kind: states,   config: states.yaml,   output: runs/tiny-cpu-paper/states}
  - {name: traces,   kind: traces,   config: traces.yaml,   output: runs/tiny-cpu-paper/traces}
  - {name: sft,      kind: sft,      config: sft.yaml,      output: runs/tiny-cpu-paper/sft}
  # GRPO's prompts: 30,000 more states over the same range from another seed (a fresh block of 2,000 a round); its
  # test split, 2,000 states, is the validation set that picks GRPO's best round (never the judged held-out set)
  - {name: grpo_states, kind: states, config: states.yaml, output: runs/tiny-cpu-paper/grpo-states,
     args: [--out, runs/tiny-cpu-paper/grpo-states, --n, "30000", --n_test, "2000", --seed, "8"]}
  - {name: grpo,     kind: grpo,     config: grpo.yaml,     output: runs/tiny-cpu-paper/grpo}
  # the hint refresh: GRPO's prompts carry no hints and the agent stops reading them; 100 SFT steps on the recipe's
  # own 5,000 teacher rows from the GRPO agent bring hint reading back (no new teacher row)
  - {name: refresh,  kind: sft,      config: sft.yaml,      output: runs/tiny-cpu-paper/refresh,
     args: [--model_name_or_path, runs/tiny-cpu-paper/grpo, --build_tiny_model, "false", --copy_warmup_steps, "0",
            --output_dir, runs/tiny-cpu-paper/refresh, --max_steps, "100", --learning_rate, "2.0e-4",
            --lr_scheduler_type, constant, --warmup_steps, "0", --curve_every, "0", --save_steps, "100"]}
  - {name: profile,  kind: profile,  config: profile.yaml,  output: runs/tiny-cpu-paper/profile}
  - {name: hints,    kind: hints,    config: hints.yaml,    output: runs/tiny-cpu-paper/hints}
  - {name: reprompt, kind: reprompt, config: reprompt.yaml, output: runs/tiny-cpu-paper/reprompt}
  - {name: eval,     kind: eval,     config: eval.yaml,     output: runs/tiny-cpu-paper/eval}
  - {name: report,   kind: report,   config: report.yaml,   output: runs/tiny-cpu-paper/report}
