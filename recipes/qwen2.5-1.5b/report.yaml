eval_dir: runs/qwen2.5-1.5b/eval
out: runs/qwen2.5-1.5b/report
main: grpo
base: sft
training_dirs: [runs/qwen2.5-1.5b/sft, runs/qwen2.5-1.5b/grpo]
reprompt_dir: runs/qwen2.5-1.5b/reprompt
