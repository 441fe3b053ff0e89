# A Ray cluster through hydra-ray-launcher (pip install hydra-ray-launcher):
# hydra/launcher=ray_cluster hydra.launcher.ray.init.address=<head>:6379
defaults:
  - ray
ray:
  init:
    address: null
  remote:
    num_cpus: 1
