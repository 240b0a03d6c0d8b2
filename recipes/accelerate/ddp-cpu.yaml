# Two processes on CPU (gloo): the DDP path of recipes/accelerate/ddp.yaml, runnable on any machine.
#   accelerate launch --config_file recipes/accelerate/ddp-cpu.yaml recipes/sft.py --config recipes/tiny-cpu/sft.yaml
# distributed_type MULTI_GPU picks accelerate's torchrun launcher, which starts the processes (its MULTI_CPU
# launcher starts one unless mpirun is set up); the recipe's `use_cpu: true` then joins them in a gloo group
# (accelerate reports MULTI_CPU). use_cpu here must stay false, or accelerate falls back to one process.
compute_environment: LOCAL_MACHINE
debug: false
distributed_type: MULTI_GPU
downcast_bf16: 'no'
dynamo_config:
  dynamo_backend: 'NO'
machine_rank: 0
main_process_ip: 127.0.0.1
main_training_function: main
mixed_precision: 'no'
num_machines: 1
num_processes: 2
rdzv_backend: static
same_network: true
use_cpu: false
