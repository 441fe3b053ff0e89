# TorchRL logger backend: tensorboard (pip install -e '.[tensorboard]').
# Schema and ranges: pirl.agents.options.LoggerConfig.
backend: tensorboard
