"""``pirl.summarize`` on a fake sweep of hand-written eval.json files: the grouped means
and standard errors over seeds in summary.md, and the per-job rows of summary.csv, are
the values computed by hand; a directory without jobs is one line."""

import csv
import json

import pytest
import yaml

from pirl.summarize import main, summarize

#: (job, phi, seed, return_paper mean, return_discounted mean, cut episodes),
#: the jobs numbered out of the order of their groups.
JOBS = [
    ("0", "0.9", 1, -0.36, -0.18, 4),
    ("1", "0.5", 0, -0.20, -0.10, 0),
    ("2", "0.5", 2, -0.27, -0.15, 1),
    ("3", "0.9", 0, -0.30, -0.16, 0),
    ("4", "0.5", 1, -0.22, -0.11, 2),
]

#: By hand. φ = 0.5: paper −0.20, −0.22, −0.27: mean −0.23, deviations 0.03, 0.01,
#: −0.04, variance 0.0026/2 = 0.0013, SE √(0.0013/3) = 0.020817; discounted −0.10,
#: −0.11, −0.15: mean −0.12, variance 0.0014/2, SE √(0.0007/3) = 0.015275; 3 cut.
#: φ = 0.9: paper −0.36, −0.30: mean −0.33, variance 2·0.03², SE 0.03; discounted
#: −0.18, −0.16: mean −0.17, SE 0.01; 4 cut.
TABLE = [
    "| agent.phi | seeds | return_paper (mean ± SE) | return_discounted (mean ± SE) | cut |",
    "|---|---|---|---|---|",
    "| 0.5 | 3 | -0.23000 ± 0.02082 | -0.12000 ± 0.01528 | 3 |",
    "| 0.9 | 2 | -0.33000 ± 0.03000 | -0.17000 ± 0.01000 | 4 |",
]


def _result(paper: float, discounted: float, cut: int, phi: str, seed: int) -> dict:
    return {
        # sem and median are the job's own (over its episodes); the table's SE is over seeds
        "return_paper": {"mean": paper, "sem": 0.5, "median": paper + 0.01},
        "return_discounted": {"mean": discounted, "sem": 0.25, "median": discounted + 0.01},
        "episodes": 1000,
        "cut_episodes": cut,
        "flow": "bk",
        "agent": "pc",
        "baseline": "physicist",
        "phi": float(phi),
        "seed": seed,
    }


def _sweep(root):
    for job, phi, seed, paper, discounted, cut in JOBS:
        (root / job / ".hydra").mkdir(parents=True)
        overrides = ["flow=bk", f"agent.phi={phi}", f"seed={seed}"]  # flow is the same in every job: not swept
        (root / job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
        (root / job / "eval.json").write_text(json.dumps(_result(paper, discounted, cut, phi, seed)))
    return root


def test_summary_md_groups_by_phi_with_mean_and_se_over_seeds(tmp_path):
    text = summarize(_sweep(tmp_path))
    assert text.splitlines() == TABLE
    assert (tmp_path / "summary.md").read_text() == text


def test_summary_csv_has_each_job_with_its_own_values(tmp_path):
    summarize(_sweep(tmp_path))
    with (tmp_path / "summary.csv").open(newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert reader.fieldnames[:4] == ["job", "agent.phi", "seed", "return_paper_mean"]  # flow=bk is not swept
    assert [row["job"] for row in rows] == ["0", "1", "2", "3", "4"]
    for row, (job, phi, seed, paper, discounted, cut) in zip(rows, JOBS, strict=True):
        assert (row["job"], row["agent.phi"], row["seed"]) == (job, phi, str(seed))
        assert float(row["return_paper_mean"]) == paper and float(row["return_discounted_mean"]) == discounted
        assert float(row["return_paper_sem"]) == 0.5 and float(row["return_discounted_sem"]) == 0.25
        assert float(row["return_paper_median"]) == paper + 0.01
        assert float(row["return_discounted_median"]) == discounted + 0.01
        assert int(row["cut_episodes"]) == cut and int(row["episodes"]) == 1000
        assert (row["flow"], row["agent"], row["baseline"], float(row["phi"])) == ("bk", "pc", "physicist", float(phi))


def test_a_directory_without_jobs_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([str(tmp_path)])
    assert exit_.value.code == 2
    assert capsys.readouterr().err == f"error: no Hydra jobs (.hydra/overrides.yaml) under {tmp_path}\n"
