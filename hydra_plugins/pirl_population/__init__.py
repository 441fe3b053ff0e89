"""pirl's Hydra launcher ``hydra/launcher=population``: a multirun's jobs that differ only
in batchable keys run as one population (:mod:`pirl.agents.population`)."""
