# python -m pirl.train flow=<bk|bk_colored|abc> agent=<a2c|ppo|pc|optimal|hybrid|ap_paper> baseline=<physicist|critic|none>
# The defaults are the actor-physicist on the colored BK flow with the paper's budget (250 episodes).
defaults:
  - run_schema
  - flow: bk_colored
  - agent: a2c
  - collector: default
  - optim: default
  - loss: default
  # after agent, optim and loss: a baseline preset (baseline=tracking) sets their defaults
  - baseline: physicist
  - logger: csv
  - train: default
  - eval: default
  - override hydra/job_logging: pirl
  - _self_

hydra:
  callbacks:
    run_directory:  # an unusable run or sweep directory is one line, not a traceback
      _target_: pirl.cli.RunDirectoryCheck
  job:
    name: train  # the job log is <run dir>/train.log
  run:
    dir: outputs/train/${flow.name}/${agent.name}-${baseline.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
