rules: tank
eval_dir: runs/tiny-cpu-tank/eval
out: runs/tiny-cpu-tank/report
