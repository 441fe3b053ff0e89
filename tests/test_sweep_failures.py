"""Sweeps keep going: in a multirun where one job has a bad φ, the other jobs finish
and keep their results, and ``pirl.summarize`` lists the failed job with its error."""

import json
import subprocess
import sys

import pytest
import yaml
from sweeps import hydra_main

from pirl.summarize import summarize

MESSAGE = "ValueError: agent.phi must be in [-5, 5], got -9.0"


#: the launcher's overrides: joblib with one worker process (its jobs still out of the
#: launching process), which is all the test needs of it
LAUNCHERS = {"basic": ["hydra/launcher=basic"], "joblib": ["hydra/launcher=joblib", "hydra.launcher.n_jobs=1"]}


@pytest.mark.parametrize("launcher", list(LAUNCHERS))
def test_one_failing_job_leaves_the_others_and_is_summarized(tmp_path, launcher, monkeypatch, capfd):
    """The sweep in this process (joblib's jobs in its worker, whose output capfd reads too)."""
    sweep = tmp_path / launcher
    command = ["-m", "agent=pc", "agent.phi=0.5,-9,0.9", "eval.episodes=20"]
    status = hydra_main(monkeypatch, "evaluate", *command, *LAUNCHERS[launcher], f"hydra.sweep.dir={sweep}")
    out = capfd.readouterr()
    # Hydra runs every job, then re-raises the first failure: exit status 1, one line, no traceback.
    assert status == 1, out.err[-3000:]
    assert "error: agent.phi must be in [-5, 5], got -9.0" in out.err.splitlines()
    assert "Traceback" not in out.err
    assert out.out.count("return_paper=") == 2
    assert [(sweep / job / "eval.json").exists() for job in ("0", "1", "2")] == [True, False, True]
    assert json.loads((sweep / "2" / "eval.json").read_text())["phi"] == 0.9
    log = (sweep / "1" / "evaluate.log").read_text().strip().splitlines()
    assert len(log) == 1 and log[0].endswith(f"[pirl.cli][ERROR] - job failed: {MESSAGE}")

    if launcher == "basic":  # the CLI once; the joblib sweep's summary in this process
        summary = subprocess.run([sys.executable, "-m", "pirl.summarize", str(sweep)], capture_output=True, text=True)
        assert summary.returncode == 0, summary.stderr[-3000:]
        text = summary.stdout
    else:
        text = summarize(sweep)
    assert "| 0.5 | 1 |" in text and "| 0.9 | 1 |" in text
    assert f"- `1` (agent.phi=-9): {MESSAGE}" in text
    assert (sweep / "summary.md").read_text() == text
    assert (sweep / "summary.csv").read_text().count("\n") == 3  # header and the two finished jobs


def _job(sweep, name: str, phi: str):
    job = sweep / name
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"agent.phi={phi}"]))
    return job


def test_summarize_lists_unreadable_and_unfinished_jobs(tmp_path):
    summary = {"mean": -0.2, "sem": 0.01, "median": -0.19}
    good = {"return_paper": summary, "return_discounted": summary, "cut_episodes": 0}
    (_job(tmp_path, "0", "0.5") / "eval.json").write_text(json.dumps(good))
    (_job(tmp_path, "1", "0.6") / "eval.json").write_text(json.dumps(good)[:20])
    (_job(tmp_path, "2", "0.7") / "eval.json").write_text(json.dumps({"return_paper": summary}))
    _job(tmp_path, "3", "0.8")
    lines = summarize(tmp_path).splitlines()
    assert "| 0.5 | 1 | -0.20000 ± nan | -0.20000 ± nan | 0 |" in lines
    assert any(line.startswith("- `1` (agent.phi=0.6): unreadable eval.json: ") for line in lines)
    assert "- `2` (agent.phi=0.7): eval.json lacks return_discounted, cut_episodes" in lines
    assert "- `3` (agent.phi=0.8): no eval.json and no error in the job log (still running, or killed)" in lines
