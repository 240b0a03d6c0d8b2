out: runs/qwen2.5-1.5b/states
n: 100000
n_test: 2000
seed: 7
prompt_style: full
