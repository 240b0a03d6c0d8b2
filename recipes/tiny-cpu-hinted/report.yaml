eval_dir: runs/tiny-cpu-hinted/eval
out: runs/tiny-cpu-hinted/report
main: sft
base: null
training_dirs: [runs/tiny-cpu-hinted/sft]
reprompt_dir: runs/tiny-cpu-hinted/reprompt
