"""``python -m pirl.report`` (console script ``pirl-report``): :func:`pirl.report.write_report`
in Hydra's run directory, with one summary line on stdout.

Examples::

    python -m pirl.report                          # experiment=paper at the paper's sizes
    python -m pirl.report report.quick=true        # every size shrunk: a smoke run
    python -m pirl.report report.launcher=slurm    # the same sweeps on a SLURM cluster
"""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pirl.cli import report_errors
from pirl.report import write_report
from pirl.schema import CONFIG_PATH


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="report")
@report_errors
def main(cfg: DictConfig) -> None:
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    done = write_report(cfg, out_dir)
    print(
        f"wrote {out_dir / 'REPORT.md'}: {done['jobs_run']} jobs run, {done['jobs_reused']} reused, "
        f"{len(done['figures'])} figures, {done['seconds']:.0f} s"
    )
