"""A fault for the cluster tests (tests/test_cluster.py): a Hydra callback, pickled with
the launch to the worker that runs a group, that signals the worker's own process once
the group's ``population.pt`` reports iteration ``iteration`` — on its first attempt
only (the marker file says it fired). Importable by the workers through PYTHONPATH."""

import os
import signal
import threading
import time
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback

from pirl.io import load_checkpoint


class SignalAtIteration(Callback):
    def __init__(self, job: str, iteration: int, marker: str, signal: str = "SIGKILL"):
        self.job, self.iteration, self.marker, self.signal = str(job), iteration, Path(marker), signal

    def on_job_start(self, config, **kwargs) -> None:
        out = Path(HydraConfig.get().runtime.output_dir)
        if out.name == self.job and not self.marker.exists():
            threading.Thread(target=self._watch, args=(out / "population.pt",), daemon=True).start()

    def _watch(self, path: Path) -> None:
        while True:
            try:
                state = load_checkpoint(path)
            except ValueError:  # not written yet
                state = {"iteration": 0, "finished": False}
            if state["finished"]:
                return
            if state["iteration"] >= self.iteration:
                self.marker.write_text(str(state["iteration"]))
                os.kill(os.getpid(), getattr(signal, self.signal))
                return
            time.sleep(0.01)
