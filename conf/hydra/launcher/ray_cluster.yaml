# The population launcher on a Ray cluster, one Ray task per group:
# hydra/launcher=ray_cluster [hydra.launcher.ray.address=auto|ray://<head>:10001]
# (pip install 'pirl[ray]'; the same as hydra/launcher=population hydra.launcher.backend=ray)
defaults:
  - population
backend: ray
