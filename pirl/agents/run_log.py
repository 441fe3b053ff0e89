"""A training run's TorchRL log (``logger.backend``: csv, tensorboard, wandb, none),
fed from its learning curve.

Every ``logger.log_every`` iterations and at the end, the curve's rows since the last
flush go to the logger, each at step = its iteration: ``episodes`` (whole training
episodes so far), ``mean_return`` (where whole episodes ended) and ``mean_gain`` (gain
actions), so that a run of any length writes its log. Resuming at iteration k, the
CSV log first loses its rows past k (logged between the checkpoint and the kill, and
logged again by the resumed run).
"""

from __future__ import annotations

import math
from pathlib import Path

from omegaconf import DictConfig

from pirl.curve import LearningCurve
from pirl.io import atomic_write_bytes


class RunLog:
    """The logger of ``cfg.logger`` under ``out_dir/train``, fed by :meth:`update`."""

    def __init__(self, cfg: DictConfig, out_dir: Path, resumed_iteration: int | None = None):
        self.every = int(cfg.logger.log_every)
        # rows up to the last flush before the checkpoint are in the log already
        self.logged = 0 if resumed_iteration is None else resumed_iteration // self.every * self.every
        self.logger = None
        if cfg.logger.backend == "none":
            return
        from torchrl.record.loggers import get_logger

        self.logger = get_logger(cfg.logger.backend, logger_name=str(out_dir), experiment_name="train")
        if cfg.logger.backend == "csv" and resumed_iteration is not None:  # the CSV files open on their first row
            for path in (Path(self.logger.experiment.log_dir) / "scalars").glob("*.csv"):
                rows = path.read_text().splitlines(keepends=True)
                kept = [row for row in rows if int(row.split(",", 1)[0]) <= self.logged]
                atomic_write_bytes(path, "".join(kept).encode())

    def due(self, iteration: int) -> bool:
        """Whether :meth:`update` flushes after ``iteration``."""
        return self.logger is not None and iteration % self.every == 0

    def update(self, curve: LearningCurve, final: bool = False) -> None:
        """Flush the rows of ``curve`` since the last flush, every ``log_every`` iterations
        (and whatever the count when ``final``)."""
        if self.logger is None or not len(curve) or not (final or self.due(curve.iteration[-1])):
            return
        for row in range(len(curve)):
            iteration = curve.iteration[row]
            if iteration <= self.logged:
                continue
            self.logger.log_scalar("episodes", curve.episodes[row], step=iteration)
            for name in ("mean_return", "mean_gain"):
                value = getattr(curve, name)[row]
                if not math.isnan(value):
                    self.logger.log_scalar(name, value, step=iteration)
        self.logged = curve.iteration[-1]
