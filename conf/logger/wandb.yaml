# TorchRL logger backend: wandb (pip install -e '.[wandb]').
# Schema and ranges: pirl.agents.options.LoggerConfig.
backend: wandb
