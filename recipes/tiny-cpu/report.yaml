eval_dir: runs/tiny-cpu/eval
out: runs/tiny-cpu/report
main: grpo
base: sft
