# TorchRL logger backend: csv (the default: CSV files under <run dir>/train/).
# Schema and ranges: pirl.agents.options.LoggerConfig.
backend: csv
