# A multirun's jobs that differ only in batchable keys (seed, baseline.phi, agent.phi,
# agent.actor.init_gain, optim.lr, loss.entropy_coeff) run as one population in one
# process: hydra/launcher=population (hydra_plugins/pirl_population, pirl.agents.population).
# On a cluster: hydra.launcher.backend=ray (one Ray task per group) or submitit (one
# SLURM array element per group); README "On a cluster".
defaults:
  - pirl_population
# local: this machine; ray: hydra.launcher.ray.*; submitit: hydra.launcher.submitit.*
backend: local
# the most jobs in one group (null: a whole population)
max_group_size: null
# backend=local: groups at a time, each in a worker process of its own (1: in this one)
n_groups_parallel: 1
