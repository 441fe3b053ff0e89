"""pirl's Hydra plugins: the launcher ``hydra/launcher=population`` (a multirun's jobs that
differ only in batchable keys run as one population, :mod:`pirl.agents.population`) and
the sweeper ``hydra/sweeper=pirl_jobs`` (a multirun of an explicit list of jobs)."""
