eval_dir: runs/tiny-cpu-paper/eval
out: runs/tiny-cpu-paper/report
main: grpo
base: sft
training_dirs: [runs/tiny-cpu-paper/sft, runs/tiny-cpu-paper/grpo]
reprompt_dir: runs/tiny-cpu-paper/reprompt
# the stage ablation table: these rows in order, then the GRPO agent's protocol (i) wrong first answers replayed
# with each reprompt arm (eval.yaml reprompt_compare)
ablation: ["untrained=tiny-model", "SFT warm-up=sft", "+ GRPO (first attempt), + distilled reprompting live=grpo"]
