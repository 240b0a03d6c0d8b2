eval_dir: runs/tiny-cpu-paper/eval
out: runs/tiny-cpu-paper/report
main: refresh
base: sft
training_dirs: [runs/tiny-cpu-paper/sft, runs/tiny-cpu-paper/grpo, runs/tiny-cpu-paper/refresh]
reprompt_dir: runs/tiny-cpu-paper/reprompt
# the stage ablation table: these rows in order, then the refreshed agent's protocol (i) wrong first answers replayed
# with each reprompt arm (eval.yaml reprompt_compare)
ablation: ["untrained=tiny-model", "SFT warm-up=sft", "+ GRPO (first attempt)=grpo",
           "+ hint refresh (first attempt), + distilled reprompting live=refresh"]
