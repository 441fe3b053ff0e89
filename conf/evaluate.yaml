# python -m pirl.evaluate flow=<bk|bk_colored|abc> agent=<pc|optimal> agent.phi=<phi> eval.episodes=<n> seed=<s>
defaults:
  - evaluate_schema
  - flow: bk_colored
  - agent: pc
  - eval: default
  - override hydra/job_logging: pirl
  - _self_

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/multirun/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
