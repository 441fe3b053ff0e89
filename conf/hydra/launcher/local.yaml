# Local processes through hydra-joblib-launcher: hydra/launcher=local
defaults:
  - joblib
n_jobs: 2
