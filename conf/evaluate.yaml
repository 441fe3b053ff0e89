# python -m pirl.evaluate flow=<bk|bk_colored|abc> agent=<pc|optimal> agent.phi=<phi> eval.episodes=<n> seed=<s>
# A trained agent: python -m pirl.evaluate agent=a2c agent.checkpoint=<run dir>/checkpoint.pt (with its training config)
defaults:
  - run_schema
  - flow: bk_colored
  - agent: pc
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
    name: evaluate  # the job log is <run dir>/evaluate.log
  run:
    dir: outputs/evaluate/${flow.name}/${agent.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/evaluate/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
