eval_dir: runs/tiny-cpu/eval
out: runs/tiny-cpu/report
main: grpo
base: sft
training_dirs: [runs/tiny-cpu/sft, runs/tiny-cpu/grpo]
reprompt_dir: runs/tiny-cpu/reprompt
