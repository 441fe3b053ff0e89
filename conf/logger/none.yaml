# TorchRL logger backend: none (no log).
# Schema and ranges: pirl.agents.options.LoggerConfig.
backend: none
