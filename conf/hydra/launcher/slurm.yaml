# The population launcher on SLURM, one job-array element per group:
# hydra/launcher=slurm hydra.launcher.submitit.partition=<name> (pip install 'pirl[slurm]';
# the same as hydra/launcher=population hydra.launcher.backend=submitit)
defaults:
  - population
backend: submitit
submitit:
  executor: slurm
  timeout_min: 60
  cpus_per_task: 1
  mem_gb: 4
