# Slurm through hydra-submitit-launcher: one array job per sweep, one task per run.
#   python -m trl_unlearn -m hydra/launcher=slurm hydra.launcher.partition=<yours> seed=42,43,44 method.beta=0.01,0.1,1.0
# The same sweep runs on one machine with hydra/launcher=submitit_local or joblib.
defaults:
  - submitit_slurm
  - _self_

timeout_min: 60
cpus_per_task: 2      # one torch thread per run; the second core steps the vectorised env
tasks_per_node: 1
mem_gb: 8
nodes: 1
array_parallelism: 64
setup:
  - export TRL_UNLEARN_PROGRESS=0
