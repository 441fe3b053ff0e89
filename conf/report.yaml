# python -m pirl.report [experiment=paper] [report.quick=true] [report.launcher=slurm] [hydra.launcher.backend=ray]
# Runs the experiment's sweeps (reusing finished jobs in the run directory), then
# writes REPORT.md and one PNG per figure there.
defaults:
  - report_schema
  - experiment: paper
  - override hydra/job_logging: pirl
  # its hydra.launcher.* overrides are checked here and passed on to the sweeps
  - override hydra/launcher: population
  - _self_

hydra:
  callbacks:
    run_directory:  # an unusable run or sweep directory is one line, not a traceback
      _target_: pirl.cli.RunDirectoryCheck
  job:
    name: report
  run:
    dir: outputs/report/${experiment.name}/quick=${report.quick}
