rules: greenhouse
eval_dir: runs/tiny-cpu-greenhouse/eval
out: runs/tiny-cpu-greenhouse/report
