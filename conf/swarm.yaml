# python -m pirl.swarm flow=<bk|bk_colored|abc|taylor_green> swarm.swimmers=M swarm.cohesion=λ marl=<pc|optimal|ppo>
# The defaults are prescribed control at the stationary optimal gains, 4 swimmers on white BK.
defaults:
  - swarm_run_schema
  - flow: bk
  - swarm: default
  - marl: pc
  - collector: default
  - optim: default
  - loss: default
  - logger: csv
  - train: default
  - eval: default
  - override hydra/job_logging: pirl
  - _self_

# The learners' batches: 16 swarms × 50 steps. The physicist's fixed gains are not the
# learner's, and the advantage bootstraps on it at each batch's end only: 50-step rollouts
# keep that bias small (docs/swarm_training.md).
collector:
  num_envs: 16
  rollout_steps: 50

hydra:
  callbacks:
    run_directory:  # an unusable run or sweep directory is one line, not a traceback
      _target_: pirl.cli.RunDirectoryCheck
  job:
    name: swarm  # the job log is <run dir>/swarm.log
  run:
    dir: outputs/swarm/${flow.name}/${marl.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/swarm/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
