eval_dir: runs/tiny-cpu-hinted/eval
out: runs/tiny-cpu-hinted/report
main: grpo
base: null
training_dirs: [runs/tiny-cpu-hinted/sft, runs/tiny-cpu-hinted/grpo]
