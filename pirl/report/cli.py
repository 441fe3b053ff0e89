"""``python -m pirl.report`` (console script ``pirl-report``): :func:`pirl.report.write_report`
in Hydra's run directory, with one summary line on stdout.

Examples::

    python -m pirl.report                          # experiment=paper at the paper's sizes
    python -m pirl.report report.quick=true        # every size shrunk: a smoke run
    python -m pirl.report report.launcher=slurm    # the same sweeps on a SLURM cluster
    python -m pirl.report hydra.launcher.backend=ray   # the population launcher's groups on Ray

The report's ``hydra.launcher.*`` overrides are passed on to its sweeps' launcher (the
population launcher's: ``report.launcher`` population, slurm or ray_cluster).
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
    hydra = HydraConfig.get()
    options = [o for o in hydra.overrides.hydra if o.startswith("hydra.launcher.")]
    done = write_report(cfg, out_dir, launcher_options=options)
    print(
        f"wrote {out_dir / 'REPORT.md'}: {done['jobs_run']} jobs run, {done['jobs_reused']} reused, "
        f"{len(done['figures'])} figures, {done['seconds']:.0f} s"
    )
