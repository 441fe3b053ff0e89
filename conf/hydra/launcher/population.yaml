# A multirun's jobs that differ only in batchable keys (seed, baseline.phi, agent.phi,
# agent.actor.init_gain, optim.lr, loss.entropy_coeff) run as one population in one
# process: hydra/launcher=population (hydra_plugins/pirl_population, pirl.agents.population).
defaults:
  - pirl_population
# populations (and lone jobs) at a time, each in a worker process of its own (1: in this one)
n_groups_parallel: 1
