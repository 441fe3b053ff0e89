"""The report's tables, from the cells of :func:`pirl.report.results.results`: Table II
extended (markdown and ``table2.csv``), the references (best constant gain, cells
outside Table II) and which methods diverged.
"""

from __future__ import annotations

import csv
import io
import math

from pirl.report.plan import Plan
from pirl.report.results import Loaded, Results, cell
from pirl.stats import mean_se


def divergence(plan: Plan, res: Results) -> str:
    """Which methods lost the target in some seeds (episodes cut at max_separation),
    a method of the regret table named as such (its labels repeat Table II's)."""
    counts = []
    for method, spec in plan.cfg.experiment.methods.items():
        cells = [c for c in res[method].values() if c]
        diverged, seeds = sum(c["diverged"] for c in cells), sum(c["n"] for c in cells)
        if diverged:
            where = " (regret table)" if spec.table == "regret" else ""
            counts.append(f"{spec.label}{where} {diverged} of {seeds}")
    if not counts:
        return "No evaluation episode of any seed was cut at `max_separation`."
    return (
        "Seeds whose evaluation had episodes cut at `max_separation` (a policy that lost "
        f"its target, whose cost then dominates the mean): {', '.join(counts)}."
    )


def format_cell(cell: dict | None, signed: bool = False) -> str:
    """``mean ± se`` to 4 decimals (no SE for one seed); ``failed`` where no seed finished."""
    if cell is None:
        return "failed"
    se = "" if math.isnan(cell["se"]) else f" ± {cell['se']:.4f}"
    return f"{cell['mean']:{'+' if signed else ''}.4f}{se}"


def _learners_fmt(cell: dict | None) -> str:
    """A ``learners`` method's cell (``ap_paper``, many independent learners whose
    divergences dominate the mean): :func:`format_cell`, then the median and the diverged share."""
    if cell is None:
        return format_cell(cell)
    return f"{format_cell(cell)} (median {cell['median']:.4f}; {cell['diverged']} of {cell['n']} diverged)"


def table2(plan: Plan, res: Results) -> tuple[str, str]:
    """Table II extended, as markdown and as CSV. AP − PC is the difference of the two
    cells' means with the SE √(se_AP² + se_PC²) (independent seeds); a ``learners``
    method's cell also gives its median and its share of diverged learners."""
    methods = {name: spec for name, spec in plan.cfg.experiment.methods.items() if spec.table == "table2"}
    header = ["flow", "φ", "paper PC", "paper AP", *(m.label for m in methods.values()), "AP − PC", "paper AP − PC"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["flow", "phi", "paper_pc", "paper_ap", *(f"{m}_{s}" for m in methods for s in ("mean", "se"))])
    for row in plan.cfg.experiment.rows:
        key = (row.flow, float(row.phi))
        cells = [res[m].get(key) for m in methods]
        pc, ap = res["pc"].get(key), res["ap"].get(key)
        gain = {"mean": ap["mean"] - pc["mean"], "se": (ap["se"] ** 2 + pc["se"] ** 2) ** 0.5} if pc and ap else None
        shown = [
            (_learners_fmt if spec.learners else format_cell)(c)
            for spec, c in zip(methods.values(), cells, strict=True)
        ]
        out = [row.flow, f"{row.phi:g}", f"{row.paper_pc:.5f}", f"{row.paper_ap:.5f}", *shown]
        out += [format_cell(gain, signed=True), f"{row.paper_ap - row.paper_pc:+.4f}"]
        lines.append("| " + " | ".join(out) + " |")
        flat = [v for c in cells for v in ((c["mean"], c["se"]) if c else ("", ""))]
        writer.writerow([row.flow, row.phi, row.paper_pc, row.paper_ap, *flat])
    return "\n".join(lines) + "\n", buffer.getvalue()


def references(plan: Plan, res: Results, discounted: Results) -> str:
    """The best constant gain of each row flow (over PC's gains), then every cell
    outside Table II (other flows, methods with ``table: references``) but the regret
    table's, in both metrics."""
    lines = [
        "| flow | controller | φ | return_paper | return_discounted |",
        "|---|---|---|---|---|",
    ]
    for flow in plan.flows:
        candidates = {phi: c for (f, phi), c in res["pc"].items() if f == flow and c}
        if candidates:
            best = max(candidates, key=lambda p: candidates[p]["mean"])
            gains = ", ".join(f"{p:g}" for p in sorted(candidates))
            lines.append(
                f"| {flow} | best PC over φ ∈ {{{gains}}} | {best:g} | {format_cell(candidates[best])} | "
                f"{format_cell(discounted['pc'][(flow, best)])} |"
            )
    for method, spec in plan.cfg.experiment.methods.items():
        if spec.table in ("regret", "swarm"):
            continue
        for key, found in sorted(res[method].items(), key=lambda kv: (kv[0][0], kv[0][1] or 0.0)):
            flow, phi = key
            if spec.table == "references" or flow not in plan.flows:
                gain = "—" if phi is None else f"{phi:.4g}"
                cells = f"{format_cell(found)} | {format_cell(discounted[method][key])}"
                lines.append(f"| {flow} | {spec.label} | {gain} | {cells} |")
    return "\n".join(lines) + "\n"


def format_percent(values: list[float]) -> str:
    """``mean ± se`` of fractions, in percent to 2 decimals (no SE for one value)."""
    mean, se = mean_se([100 * v for v in values])
    return f"{mean:.2f}" + ("" if math.isnan(se) else f" ± {se:.2f}") + " %"


def regret(plan: Plan, loaded: Loaded) -> str:
    """The regret table: per flow of the ``table: regret`` methods, each one's
    return_discounted J (mean ± SE over seeds) and its regret (J* − J)/|J*| against
    ``experiment.regret_against``'s J* on the same seed (the same evaluation episodes),
    mean ± SE over the seeds both finished. Empty without regret methods."""
    experiment = plan.cfg.experiment
    methods = {m: spec for m, spec in experiment.methods.items() if spec.table == "regret"}
    if not methods:
        return ""
    lines = ["| flow | agent | return_discounted | regret (J* − J)/\\|J*\\| |", "|---|---|---|---|"]
    for flow in plan.regret_flows:
        optimum = {r["seed"]: r["return_discounted"]["mean"] for r in loaded[experiment.regret_against][(flow, None)]}
        for method, spec in methods.items():
            runs = loaded[method].get((flow, None), [])
            J = cell([r["return_discounted"]["mean"] for r in runs])
            paired = [
                (optimum[r["seed"]] - r["return_discounted"]["mean"]) / abs(optimum[r["seed"]])
                for r in runs
                if r["seed"] in optimum
            ]
            lines.append(
                f"| {flow} | {spec.label} | {format_cell(J)} | {format_percent(paired) if paired else 'failed'} |"
            )
    return "\n".join(lines) + "\n"


def differences(plan: Plan, loaded: Loaded) -> str:
    """The paired differences of ``experiment.differences``: per Table II row, for each
    ``[method, against]`` pair, the mean over the seeds both finished of the difference of
    their ``return_paper`` (the same training seed, the same evaluation episodes) ± its SE
    over those seeds. Empty without pairs."""
    experiment = plan.cfg.experiment
    if not experiment.differences:
        return ""
    methods = experiment.methods
    header = ["flow", "φ", *(f"{methods[m].label} − {methods[a].label}" for m, a in experiment.differences)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in experiment.rows:
        key, out = (row.flow, float(row.phi)), [row.flow, f"{row.phi:g}"]
        for method, against in experiment.differences:
            paired = _paired(loaded, method, against, key)
            out.append(format_cell(cell(paired), signed=True) + f" ({len(paired)})" if paired else "failed")
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines) + "\n"


def _paired(loaded: Loaded, method: str, against: str, key: tuple) -> list[float]:
    """``method``'s return_paper less ``against``'s, seed by seed, over the seeds both finished."""
    theirs = {r["seed"]: r["return_paper"]["mean"] for r in loaded[against].get(key, [])}
    return [r["return_paper"]["mean"] - theirs[r["seed"]] for r in loaded[method].get(key, []) if r["seed"] in theirs]


def open_questions(plan: Plan, loaded: Loaded, res: Results) -> str:
    """The body of the section on the paper's two open questions: for each wider-state
    method (``figures.wide_methods``), in how many Table II rows it is above the
    actor-physicist (``ap``) seed by seed, and beyond 2 paired SE; then
    :func:`_versus_best` (``res``: :func:`~pirl.report.results.results` of ``loaded``).
    Empty when the experiment has neither."""
    methods, lines = plan.cfg.experiment.methods, []
    for wide in plan.cfg.experiment.figures.wide_methods:
        rows = [cell(_paired(loaded, wide, "ap", (r.flow, float(r.phi)))) for r in plan.cfg.experiment.rows]
        rows = [c for c in rows if c is not None]
        above, beyond = sum(c["mean"] > 0 for c in rows), sum(c["mean"] > 2 * c["se"] for c in rows)
        lines.append(
            f"- {methods[wide].label} − {methods['ap'].label}, seed by seed: above 0 in {above} of "
            f"{len(rows)} rows, by more than 2 paired SE in {beyond} (the paired differences under Table II; "
            "its tail in Fig. tail)."
        )
    table, summary = _versus_best(plan, loaded, res)
    lines += [f"- {line}" for line in summary]
    return "\n".join(lines) + ("\n\n" + table if table else "\n") if lines else ""


def _versus_best(plan: Plan, loaded: Loaded, res: Results) -> tuple[str, list[str]]:
    """``experiment.versus_best``: for each ``[method, *others]`` and Table II row, the
    method against the best of the others there (the highest mean return_paper): the
    difference seed by seed ± its paired SE, and the combined SE of the two means,
    √(SE² + SE²); the table and one line per method, in how many rows it is at least that
    best within one combined SE (and within one paired SE). Empty without entries."""
    experiment = plan.cfg.experiment
    methods = experiment.methods
    lines = ["| flow | φ | method | the best of the others | its return | method − best (paired) | combined SE |"]
    lines.append("|---|---|---|---|---|---|---|")
    summary = []
    for method, *others in experiment.versus_best:
        within = {"combined": 0, "paired": 0, "rows": 0}
        for row in experiment.rows:
            key = (row.flow, float(row.phi))
            cells = {m: res[m].get(key) for m in [method, *others]}
            if any(c is None for c in cells.values()):
                continue
            best = max(others, key=lambda m: cells[m]["mean"])
            paired = cell(_paired(loaded, method, best, key))
            combined = math.hypot(cells[method]["se"], cells[best]["se"])
            within["rows"] += 1
            within["combined"] += paired["mean"] >= -combined
            within["paired"] += paired["mean"] >= -paired["se"]
            lines.append(
                f"| {row.flow} | {row.phi:g} | {methods[method].label} | {methods[best].label} | "
                f"{format_cell(cells[best])} | {format_cell(paired, signed=True)} | {combined:.4f} |"
            )
        labels = " and ".join(methods[m].label for m in others)
        best_of = f"the better of {labels}" if len(others) > 1 else labels
        summary.append(
            f"{methods[method].label} is at least {best_of} within one combined SE in "
            f"{within['combined']} of {within['rows']} rows, within one paired SE in {within['paired']}."
        )
    return ("\n".join(lines) + "\n", summary) if experiment.versus_best else ("", [])
