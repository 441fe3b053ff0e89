"""The report's swarm table: the ``pirl.swarm`` methods (``table: swarm``) over their grid of
swarms (M swimmers, cohesion λ) on each flow, per swimmer."""

from __future__ import annotations

import math
from typing import Any

from pirl.report.plan import Plan
from pirl.report.results import Loaded, cell
from pirl.report.tables import format_cell, format_percent

Point = tuple[tuple[str, Any], ...]


def swarm_methods(plan: Plan) -> list[str]:
    """The experiment's swarm methods, in order."""
    return [m for m, spec in plan.cfg.experiment.methods.items() if spec.table == "swarm"]


def _points(plan: Plan, methods: list[str], flow: str) -> list[Point]:
    """Every grid point of ``methods`` on ``flow``, in the grids' order."""
    points = [p for m in methods if flow in plan.method_flows(m) for p in plan.points(m)]
    return list(dict.fromkeys(points))


def _columns(point: Point) -> list[str]:
    return [f"{value:g}" if isinstance(value, float) else str(value) for _, value in point]


def _metric(runs: list[dict], key: str) -> dict | None:
    """Mean ± SE over the seeds of their ``key`` (a ``{"mean": …}`` of each eval.json)."""
    return cell([r[key]["mean"] for r in runs if r.get(key)])


def no_cohesion_check(plan: Plan, loaded: Loaded, method: str, flow: str) -> float | None:
    """The largest |Δ|/SE over M of the per-swimmer ``return_paper`` at λ = 0 against M = 1
    (each swimmer is then the single swimmer's problem, whatever M), the SE that of the
    evaluation noise (of the mean over seeds, from the jobs' own episode SE: a fixed
    control's seeds differ by their evaluation episodes alone); None without both."""
    cells = {}
    for (f, point), runs in loaded[method].items():
        p = dict(point) if f == flow and isinstance(point, tuple) else {}
        if runs and "swarm.swimmers" in p and p.get("swarm.cohesion", 0.0) == 0.0:
            means, sems = [r["return_paper"]["mean"] for r in runs], [r["return_paper"]["sem"] for r in runs]
            cells[p["swarm.swimmers"]] = (sum(means) / len(means), math.hypot(*sems) / len(sems))
    if 1 not in cells or len(cells) < 2:
        return None
    one, se_one = cells.pop(1)
    return max(abs(mean - one) / math.hypot(se, se_one) for mean, se in cells.values())


def swarm_table(plan: Plan, loaded: Loaded) -> str:
    """Per flow of the swarm methods: a row per grid point, each method's ``return_paper``
    per swimmer (mean ± SE over seeds; ``—`` where the method does not run that point) and,
    where its jobs measured one (white BK), its regret against the team optimum on the
    same evaluation episodes (mean ± SE over seeds); then, per method, the λ = 0 rows
    against M = 1 (:func:`no_cohesion_check`). Empty without swarm methods."""
    methods = swarm_methods(plan)
    if not methods:
        return ""
    specs = plan.cfg.experiment.methods
    parts = []
    for flow in dict.fromkeys(f for m in methods for f in plan.method_flows(m)):
        points = _points(plan, methods, flow)
        here = [m for m in methods if flow in plan.method_flows(m)]
        with_regret = [
            m for m in here if any(r.get("regret") for (f, _), rs in loaded[m].items() if f == flow for r in rs)
        ]
        keys = [key.rpartition(".")[2] for key, _ in points[0]] if points else []
        header = [*keys, *(specs[m].label for m in here), *(f"regret {specs[m].label}" for m in with_regret)]
        lines = [f"**{flow}**", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for point in points:
            out = _columns(point)
            for m in here:
                runs = loaded[m].get((flow, point), [])
                out.append(format_cell(_metric(runs, "return_paper")) if point in plan.points(m) else "—")
            for m in with_regret:
                runs = [r for r in loaded[m].get((flow, point), []) if r.get("regret")]
                out.append(format_percent([r["regret"]["mean"] for r in runs]) if runs else "—")
            lines.append("| " + " | ".join(out) + " |")
        checks = [(specs[m].label, no_cohesion_check(plan, loaded, m, flow)) for m in here]
        checks = [f"{label} {z:.2f}" for label, z in checks if z is not None]
        if checks:
            lines += ["", f"At λ = 0, the largest |Δ|/SE of a swimmer's return against M = 1: {', '.join(checks)}."]
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"
