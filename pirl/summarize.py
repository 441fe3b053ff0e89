"""``python -m pirl.summarize <multirun dir>``: one table of a Hydra sweep.

Reads every job's ``eval.json`` and ``.hydra/overrides.yaml``, writes
``summary.csv`` (one row per job) and ``summary.md`` (grouped by the swept keys other
than ``seed``: mean over seeds ± SE across seeds) into the sweep directory, and
prints the markdown. A job without a readable ``eval.json`` is listed as failed, with the
error its log recorded.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import re
import sys
from collections import defaultdict
from pathlib import Path

import yaml

from pirl.cli import JOB_FAILED
from pirl.io import atomic_write_bytes
from pirl.stats import mean_se

METRICS = ("return_paper", "return_discounted")


def _overrides(job: Path) -> dict[str, str]:
    path = job / ".hydra" / "overrides.yaml"
    items = yaml.safe_load(path.read_text()) if path.exists() else []
    return dict(item.split("=", 1) for item in items or [] if "=" in item)


def _error(job: Path) -> str:
    """The error the job's log recorded: its last ``job failed:`` line (see
    :func:`pirl.cli.report_errors`), else its last line naming an ``Error``."""
    failures, mentions = [], []
    for log in sorted(job.glob("*.log")):
        for line in log.read_text(errors="replace").splitlines():
            if JOB_FAILED in line:
                failures.append(line.split(JOB_FAILED, 1)[1].strip())
            elif "Error" in line:
                mentions.append(line.strip())
    if failures or mentions:
        return (failures or mentions)[-1]
    return "no eval.json and no error in the job log (still running, or killed)"


def _result(path: Path) -> dict | str:
    """``eval.json`` as a dict, or why it cannot be read."""
    try:
        result = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        return f"unreadable {path.name}: {err}"
    missing = [m for m in (*METRICS, "cut_episodes") if m not in result]
    stale = (
        " (written by an earlier pirl, with terminated_episodes: re-run the job)"
        if "terminated_episodes" in result
        else ""
    )
    return f"{path.name} lacks {', '.join(missing)}{stale}" if missing else result


def collect(sweep_dir: str | Path) -> tuple[list[dict], list[dict], list[str]]:
    """Rows of finished jobs, failed jobs, and the swept keys."""
    sweep_dir = Path(sweep_dir)
    jobs = sorted(
        {p.parent.parent for p in sweep_dir.rglob(".hydra/overrides.yaml")},
        key=lambda job: [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(job))],
    )
    rows, failed = [], []
    for job in jobs:
        name, overrides = str(job.relative_to(sweep_dir)), _overrides(job)
        result = _result(job / "eval.json") if (job / "eval.json").exists() else _error(job)
        if isinstance(result, dict):
            rows.append({"job": name, **overrides, "result": result})
        else:
            failed.append({"job": name, **overrides, "error": result})
    keys = sorted({k for r in rows + failed for k in r if k not in ("job", "result", "error")})
    swept = [k for k in keys if len({r.get(k) for r in rows + failed}) > 1 or k == "seed"]
    return rows, failed, swept


def grouped(rows: list[dict], swept: list[str]) -> tuple[list[str], dict[tuple, dict]]:
    """The finished jobs grouped by the swept keys other than ``seed``: the group keys,
    and per group (its key values, sorted) its ``seeds``, each metric's ``(mean, SE)``
    over the seeds' means, and its ``cut`` episodes."""
    group_keys = [k for k in swept if k != "seed"]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        groups[tuple(row.get(k, "") for k in group_keys)].append(row)
    return group_keys, {
        key: {
            "seeds": len(members),
            **{metric: mean_se([m["result"][metric]["mean"] for m in members]) for metric in METRICS},
            "cut": sum(m["result"]["cut_episodes"] for m in members),
        }
        for key, members in sorted(groups.items())
    }


def markdown(rows: list[dict], failed: list[dict], swept: list[str]) -> str:
    """The grouped table (mean over seeds ± SE), then the failed jobs."""
    group_keys, groups = grouped(rows, swept)
    header = [*group_keys, "seeds", *(f"{m} (mean ± SE)" for m in METRICS), "cut"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, group in groups.items():
        cells = [*key, str(group["seeds"]), *(f"{group[m][0]:.5f} ± {group[m][1]:.5f}" for m in METRICS)]
        lines.append("| " + " | ".join([*cells, str(group["cut"])]) + " |")
    if failed:
        lines += ["", "Failed jobs:", ""]
        lines += [f"- `{f['job']}` ({', '.join(f'{k}={f[k]}' for k in swept if k in f)}): {f['error']}" for f in failed]
    return "\n".join(lines) + "\n"


def write_csv(rows: list[dict], swept: list[str]) -> str:
    buffer = io.StringIO()
    fields = ["job", *swept, *(f"{m}_{s}" for m in METRICS for s in ("mean", "sem", "median"))]
    fields += ["episodes", "cut_episodes", "flow", "agent", "baseline", "phi"]
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    for row in rows:
        result = row["result"]
        out = {"job": row["job"], **{k: row.get(k, "") for k in swept}}
        out |= {f"{m}_{s}": result[m][s] for m in METRICS for s in ("mean", "sem", "median")}
        out |= {k: result.get(k) for k in ("episodes", "cut_episodes", "flow", "agent", "baseline", "phi")}
        writer.writerow(out)
    return buffer.getvalue()


def summarize(sweep_dir: str | Path) -> str:
    """Write ``summary.csv`` and ``summary.md`` into ``sweep_dir``; return the markdown."""
    sweep_dir = Path(sweep_dir)
    rows, failed, swept = collect(sweep_dir)
    if not rows and not failed:
        raise ValueError(f"no Hydra jobs (.hydra/overrides.yaml) under {sweep_dir}")
    text = markdown(rows, failed, swept)
    atomic_write_bytes(sweep_dir / "summary.csv", write_csv(rows, swept).encode())
    atomic_write_bytes(sweep_dir / "summary.md", text.encode())
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", help="a Hydra multirun directory")
    args = parser.parse_args(argv)
    try:
        sys.stdout.write(summarize(args.sweep_dir))
    except ValueError as err:
        parser.exit(2, f"error: {err}\n")


if __name__ == "__main__":
    main()
