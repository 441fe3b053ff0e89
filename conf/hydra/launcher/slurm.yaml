# A SLURM cluster through hydra-submitit-launcher: hydra/launcher=slurm hydra.launcher.partition=<name>
defaults:
  - submitit_slurm
timeout_min: 60
cpus_per_task: 1
tasks_per_node: 1
mem_gb: 4
nodes: 1
