"""``python -m pirl.report report.quick=true``: the whole report at smoke size, twice."""

import importlib.util
import json
import re
import subprocess
import sys

import matplotlib.image
import pytest
from hydra import compose, initialize_config_module

from pirl.report.validate import validate

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _report(out_dir):
    cmd = [sys.executable, "-m", "pirl.report", "report.quick=true", "report.launcher=null", f"hydra.run.dir={out_dir}"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def _table2(text: str) -> list[list[str]]:
    """The body rows of the first markdown table after the Table II heading."""
    section = text.split("## Table II, extended", 1)[1]
    table = section[section.index("\n|") + 1 :].split("\n\n", 1)[0]
    return [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines()[2:]]


def test_quick_report_has_every_number_and_figure_and_reruns_nothing(tmp_path):
    stdout = _report(tmp_path)
    assert re.search(r"\d+ jobs run, 0 reused", stdout), stdout
    text = (tmp_path / "REPORT.md").read_text()
    rows = _table2(text)
    assert len(rows) == 8  # the paper's rows
    number = re.compile(r"^[+-]?\d+\.\d+( ± \d+\.\d+)?$")
    for row in rows:
        for cell in row[2:]:
            assert number.match(cell), (row, cell)
    figures = re.findall(r"!\[[^]]*\]\(([^)]+\.png)\)", text)
    assert len(figures) >= 7
    for name in figures:
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 5000, name
        assert matplotlib.image.imread(tmp_path / name).size > 0

    def results():  # what the jobs and the figures computed (runs.json logs the report's own runs)
        files = (p for p in tmp_path.rglob("*") if p.suffix in (".json", ".npz", ".pt") and p.name != "runs.json")
        return {p: p.stat().st_mtime_ns for p in files}

    cached = results()

    stdout = _report(tmp_path)
    assert re.search(r": 0 jobs run, \d+ reused", stdout), stdout
    assert results() == cached  # nothing recomputed, nothing rewritten
    runs = json.loads((tmp_path / "runs.json").read_text())
    assert len(runs) == 2 and runs[0]["jobs_run"] > 0 and runs[1]["jobs_run"] == 0


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("experiment.quick.seeds=0", "experiment.quick.seeds must be"),
        ("experiment.full.eval_episodes=-1", "experiment.full.eval_episodes must be"),
        ("experiment.methods.hybrid.checkpoint_from=nope", "experiment.methods.hybrid.checkpoint_from must be one of"),
        ("experiment.methods.pc.entry=fit", "experiment.methods.pc.entry must be one of"),
        ("report.parallel=0", "report.parallel must be"),
        ("threads=0", "threads must be"),
        ("experiment.quick.horizon=0.07", "experiment.quick.horizon: flow.horizon must be an integer multiple"),
        ("experiment.full.horizon=-1", "experiment.full.horizon: flow.horizon must be"),
    ],
)
def test_bad_report_config_is_named(override, message):
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        cfg = compose(config_name="report", overrides=[override])
    with pytest.raises(ValueError, match=re.escape(message)):
        validate(cfg)


def test_a_launcher_whose_plugin_is_missing_is_named(monkeypatch):
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        cfg = compose(config_name="report", overrides=["report.launcher=ray_cluster"])
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ValueError, match=r"report.launcher=ray_cluster needs the Hydra plugin hydra-ray-launcher"):
        validate(cfg)
