"""pirl.report: a whole quick report (twice, the second reusing everything), Table II
and the references from hand-written jobs with known numbers, and the config's rules."""

import csv
import importlib.util
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import pytest
from fixture_runs import write_eval

import pirl.report
from pirl.curve import CURVE_FILE
from pirl.report.plan import Job, Plan
from pirl.report.results import load_results, results
from pirl.report.swarm import swarm_table
from pirl.report.tables import differences, divergence, references, regret, table2
from pirl.report.validate import validate
from pirl.schema import compose_config

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: tests/conf/experiment/small.yaml: one row per flow, PC and the actor-physicist.
SMALL = [f"hydra.searchpath=[file://{Path(__file__).parent / 'conf'}]", "experiment=small"]
QUICK = [*SMALL, "report.quick=true"]
FIGURES = [
    "s_dist.png",
    "return_val.png",
    "sep.png",
    "return.png",
    "short.png",
    "pen_n_sep.png",
    "ABC.png",
    "swarm_cost.png",
    "swarm_abc.png",
]


def _report_cli(out_dir):
    cmd = [sys.executable, "-m", "pirl.report", *QUICK, f"hydra.run.dir={out_dir}"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def _table2(text: str) -> list[list[str]]:
    """The body rows of the first markdown table after the Table II heading."""
    section = text.split("## Table II, extended", 1)[1]
    table = section[section.index("\n|") + 1 :].split("\n\n", 1)[0]
    return [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines()[2:]]


def _without_runs(text: str) -> str:
    """REPORT.md without the list of the report's runs (dates, seconds)."""
    return "\n".join(line for line in text.splitlines() if not line.startswith("- "))


def test_quick_report_has_every_number_and_figure_and_reruns_nothing(tmp_path):
    """The first run in-process (its jobs through subprocesses), the second through the CLI."""
    done = pirl.report.write_report(compose_config("report", QUICK), tmp_path, progress=False)
    # PC and AP on two flows, the optimum and PC at φ* on white BK in d = 2 and 3, a swarm
    # of 1 and of 2 under PC; one seed
    assert done["jobs_run"] == 10 and done["jobs_reused"] == 0
    assert done["figures"] == FIGURES
    text = (tmp_path / "REPORT.md").read_text()
    rows = _table2(text)
    assert [row[:2] for row in rows] == [["bk_colored", "0.574"], ["abc", "1.1"]]
    number = re.compile(r"^[+-]?\d+\.\d+( ± \d+\.\d+)?$")
    for row in rows:
        assert len(row) == 8  # flow, φ, paper PC and AP, PC, AP, AP − PC, paper AP − PC
        for cell in row[2:]:
            assert number.match(cell), (row, cell)
    regret_rows = re.findall(
        r"^\| (bk|bk_d3) \| (optimal|PC at φ\*) \| (-\d\.\d{4}) \| (-?\d+\.\d\d) % \|$", text, re.M
    )
    assert [r[:2] for r in regret_rows] == [(f, m) for f in ("bk", "bk_d3") for m in ("optimal", "PC at φ*")]
    assert [float(r[3]) for r in regret_rows][::2] == [0.0, 0.0]  # the optimum against itself
    swarm_rows = re.findall(r"^\| ([12]) \| 0 \| (-\d\.\d{4}) \| (\d+\.\d\d) % \|$", text, re.M)
    assert [r[0] for r in swarm_rows] == ["1", "2"]
    assert re.search(r"At λ = 0, the largest \|Δ\|/SE of a swimmer's return against M = 1: PC \(swarm\) \d", text)
    assert re.findall(r"!\[[^]]*\]\(([^)]+\.png)\)", text) == FIGURES
    for name in FIGURES:
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 5000, name
        assert matplotlib.image.imread(tmp_path / name).size > 0
    csv_rows = list(csv.reader(io.StringIO((tmp_path / "table2.csv").read_text())))
    assert len(csv_rows) == 3 and all(cell != "" for cell in csv_rows[1] + csv_rows[2])

    def results_files():  # what the jobs and the figures computed (runs.json logs the report's own runs)
        files = (
            p
            for p in tmp_path.rglob("*")
            if (p.suffix in (".json", ".npz", ".pt") or p.name == CURVE_FILE) and p.name != "runs.json"
        )
        return {p: p.stat().st_mtime_ns for p in files}

    cached = results_files()
    pngs = {name: (tmp_path / name).read_bytes() for name in FIGURES}

    stdout = _report_cli(tmp_path)
    assert re.search(r": 0 jobs run, 10 reused, 9 figures", stdout), stdout
    assert results_files() == cached  # nothing recomputed, nothing rewritten
    again = (tmp_path / "REPORT.md").read_text()
    assert _without_runs(again) == _without_runs(text)  # the same numbers and captions
    assert {name: (tmp_path / name).read_bytes() for name in FIGURES} == pngs  # the same figures
    runs = json.loads((tmp_path / "runs.json").read_text())
    assert len(runs) == 2 and runs[0]["jobs_run"] == 10 and runs[1]["jobs_run"] == 0
    assert again.count("jobs run") == 2


#: Hand-written per-seed results, (method, flow, φ) → [(return_paper, return_discounted), ...]
#: for seeds 0, 1, …; PC's abc row misses seed 2, AP's abc row every seed.
FIXTURE_RUNS = {
    ("pc", "bk_colored", 0.4): [(-0.20, -0.05), (-0.21, -0.05), (-0.22, -0.05)],
    ("pc", "bk_colored", 0.574): [(-0.17, -0.10), (-0.18, -0.11), (-0.19, -0.12)],
    ("pc", "bk_colored", 0.9): [(-0.16, -0.09), (-0.17, -0.10), (-0.18, -0.11)],
    ("pc", "abc", 0.8): [(-0.31, -0.20), (-0.33, -0.20), (-0.35, -0.20)],
    ("pc", "abc", 1.1): [(-0.30, -0.25), (-0.34, -0.27)],
    ("pc", "bk", 0.574): [(-0.14, -0.07), (-0.16, -0.09)],
    ("ap", "bk_colored", 0.574): [(-0.15, -0.10), (-0.16, -0.10), (-0.20, -0.10)],
}


#: White BK's regret methods, (method, flow) → return_discounted of seeds 0, 1, …; the
#: optimum's seed 1 on bk_d3 did not finish.
REGRET_RUNS = {
    ("optimal", "bk"): [-0.05, -0.06],
    ("r_pc", "bk"): [-0.09, -0.10],
    ("optimal", "bk_d3"): [-0.12],
    ("r_pc", "bk_d3"): [-0.15, -0.20],
}


@pytest.fixture
def fixture_plan(tmp_path):
    """The small experiment at its full sizes (3 seeds, the references' gains) over :data:`FIXTURE_RUNS`;
    AP's seed 1 on bk_colored had 3 episodes cut at max_separation."""
    plan = Plan(compose_config("report", SMALL), tmp_path / "jobs")
    for (method, flow, phi), seeds in FIXTURE_RUNS.items():
        for seed, (paper, discounted) in enumerate(seeds):
            cut = 3 if (method, seed) == ("ap", 1) else 0
            write_eval(Job(method, flow, phi, seed).path(plan.jobs_dir), paper, discounted=discounted, cut=cut)
    for (method, flow), returns in REGRET_RUNS.items():
        for seed, discounted in enumerate(returns):
            write_eval(Job(method, flow, None, seed).path(plan.jobs_dir), -1.0, discounted=discounted, seed=seed)
    return plan


def test_regret_is_paired_by_seed_against_the_optimum(fixture_plan):
    """Each agent's regret is the mean ± SE over seeds of (J* − J)/|J*| on the same seed:
    PC's bk seeds 0.8 and 2/3; on bk_d3 only seed 0 has both (a single value, no SE)."""
    assert regret(fixture_plan, load_results(fixture_plan)).splitlines() == [
        "| flow | agent | return_discounted | regret (J* − J)/\\|J*\\| |",
        "|---|---|---|---|",
        "| bk | optimal | -0.0550 ± 0.0050 | 0.00 ± 0.00 % |",
        "| bk | PC at φ* | -0.0950 ± 0.0050 | 73.33 ± 6.67 % |",
        "| bk_d3 | optimal | -0.1200 | 0.00 % |",
        "| bk_d3 | PC at φ* | -0.1750 ± 0.0250 | 25.00 % |",
    ]


def test_the_swarm_table_is_per_grid_point_with_the_jobs_own_regret(fixture_plan):
    """The swarm method's jobs lie at <method>/<flow>/swimmers_M/cohesion_λ/seed_s; each row
    is a grid point, its cells mean ± SE over seeds of return_paper and of the jobs' regret;
    the λ = 0 rows are compared with M = 1 in the SE of the jobs' evaluations (0.01 each:
    |−0.25 + 0.21| / √(0.01²/2 + 0.01²/3) = 4.38)."""
    runs = {1: [(-0.20, 0.40), (-0.22, 0.60)], 2: [(-0.25, 0.50), (-0.25, 0.50), (-0.25, 0.50)]}
    for swimmers, seeds in runs.items():
        for seed, (paper, share) in enumerate(seeds):
            point = (("swarm.swimmers", swimmers), ("swarm.cohesion", 0.0))
            job = Job("s_pc", "bk", None, seed, point)
            assert job.path(fixture_plan.jobs_dir).relative_to(fixture_plan.jobs_dir) == Path(
                f"s_pc/bk/swimmers_{swimmers}/cohesion_0.0/seed_{seed}"
            )
            write_eval(job.path(fixture_plan.jobs_dir), paper, seed=seed, regret={"mean": share, "sem": 0.01})
    assert swarm_table(fixture_plan, load_results(fixture_plan)).splitlines() == [
        "**bk**",
        "",
        "| swimmers | cohesion | PC (swarm) | regret PC (swarm) |",
        "|---|---|---|---|",
        "| 1 | 0 | -0.2100 ± 0.0100 | 50.00 ± 10.00 % |",
        "| 2 | 0 | -0.2500 ± 0.0000 | 50.00 ± 0.00 % |",
        "",
        "At λ = 0, the largest |Δ|/SE of a swimmer's return against M = 1: PC (swarm) 4.38.",
    ]


def test_the_figures_name_the_actor_physicist_jobs_that_did_not_finish(fixture_plan, tmp_path):
    """The figures' flow is abc, whose AP jobs the fixture lacks: one error naming them,
    before any figure is simulated."""
    message = "the figures need the actor-physicist jobs ap/abc/phi_1.1/seed_0, which did not finish"
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        pirl.report.make_figures(fixture_plan, tmp_path)
    assert not (tmp_path / "data").exists()


def test_table2_cells_are_mean_and_se_over_seeds(fixture_plan):
    """Each cell is mean ± std(ddof=1)/√n over seeds; AP − PC's SE is √(se_AP² + se_PC²);
    a cell without a finished job is ``failed``; the CSV holds the unrounded numbers."""
    markdown, table_csv = table2(fixture_plan, results(load_results(fixture_plan)))
    assert markdown.splitlines() == [
        "| flow | φ | paper PC | paper AP | PC | actor-physicist | AP − PC | paper AP − PC |",
        "|---|---|---|---|---|---|---|---|",
        "| bk_colored | 0.574 | -0.17589 | -0.18143 | -0.1800 ± 0.0058 | -0.1700 ± 0.0153 | +0.0100 ± 0.0163 "
        "| -0.0055 |",
        "| abc | 1.1 | -0.32381 | -0.36321 | -0.3200 ± 0.0200 | failed | failed | -0.0394 |",
    ]
    header, bk_colored, abc = csv.reader(io.StringIO(table_csv))
    assert header == ["flow", "phi", "paper_pc", "paper_ap", "pc_mean", "pc_se", "ap_mean", "ap_se"]
    assert bk_colored[:4] == ["bk_colored", "0.574", "-0.17589", "-0.18143"]
    expected = [-0.18, 0.01 / math.sqrt(3), -0.17, math.sqrt(0.0007 / 3)]
    assert [float(v) for v in bk_colored[4:]] == pytest.approx(expected, rel=1e-9)
    assert abc[:4] == ["abc", "1.1", "-0.32381", "-0.36321"] and abc[6:] == ["", ""]
    assert [float(v) for v in abc[4:6]] == pytest.approx([-0.32, 0.02], rel=1e-9)


def test_references_pick_the_best_pc_by_return_paper(fixture_plan):
    """The best constant gain is PC's highest mean return_paper (not the discounted one,
    which peaks elsewhere), shown in both metrics; a flow outside the rows is listed as is."""
    loaded = load_results(fixture_plan)
    text = references(fixture_plan, results(loaded), results(loaded, "return_discounted"))
    assert text.splitlines() == [
        "| flow | controller | φ | return_paper | return_discounted |",
        "|---|---|---|---|---|",
        "| bk_colored | best PC over φ ∈ {0.4, 0.574, 0.9} | 0.9 | -0.1700 ± 0.0058 | -0.1000 ± 0.0058 |",
        "| abc | best PC over φ ∈ {0.8, 1.1} | 1.1 | -0.3200 ± 0.0200 | -0.2600 ± 0.0100 |",
        "| bk | PC | 0.574 | -0.1500 ± 0.0100 | -0.0800 ± 0.0100 |",
    ]


def test_divergence_counts_the_seeds_with_cut_episodes(fixture_plan):
    """A regret-table method is named as such (its label may be a Table II column's)."""
    write_eval(Job("r_pc", "bk", None, 2).path(fixture_plan.jobs_dir), -1.0, discounted=-0.3, cut=1, seed=2)
    assert divergence(fixture_plan, results(load_results(fixture_plan))) == (
        "Seeds whose evaluation had episodes cut at `max_separation` (a policy that lost "
        "its target, whose cost then dominates the mean): actor-physicist 1 of 3, PC at φ* (regret table) 1 of 5."
    )


def test_an_eval_json_of_an_earlier_pirl_is_named_before_any_job_runs(fixture_plan, monkeypatch):
    """An eval.json with terminated_episodes and no cut_episodes (before the cut became a
    truncation): a ValueError naming the file and saying to re-run, before any job is launched."""
    path = Job("pc", "bk_colored", 0.4, 0).path(fixture_plan.jobs_dir) / "eval.json"
    stale = json.loads(path.read_text())
    stale["terminated_episodes"] = stale.pop("cut_episodes")
    path.write_text(json.dumps(stale))
    monkeypatch.setattr(pirl.report, "run_jobs", lambda *args: pytest.fail("a job was launched"))
    message = re.escape(f"{path} was written by an earlier pirl (no cut_episodes, terminated_episodes instead)")
    with pytest.raises(ValueError, match=message + ".*re-run"):
        load_results(fixture_plan)
    with pytest.raises(ValueError, match=message):
        pirl.report.write_report(fixture_plan.cfg, fixture_plan.jobs_dir.parent, progress=False)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("experiment.quick.seeds=0", "experiment.quick.seeds must be"),
        ("experiment.full.eval_episodes=-1", "experiment.full.eval_episodes must be"),
        ("experiment.methods.hybrid.checkpoint_from=nope", "experiment.methods.hybrid.checkpoint_from must be one of"),
        ("experiment.methods.pc.entry=fit", "experiment.methods.pc.entry must be one of"),
        ("experiment.methods.pc.table=column", "experiment.methods.pc.table must be one of"),
        ("experiment.methods.pc.entry=swarm", "experiment.methods.pc: the swarm table holds the pirl.swarm methods"),
        (
            "experiment.regret_against=pc",
            "experiment.regret_against must be one of the regret methods ['optimal', ",
        ),
        ("report.parallel=0", "report.parallel must be"),
        ("report.launcher=nope", "report.launcher must be one of ['basic', 'population', 'local'"),
        ("threads=0", "threads must be"),
        ("experiment.quick.horizon=0.07", "experiment.quick.horizon: flow.horizon must be an integer multiple"),
        ("experiment.full.horizon=-1", "experiment.full.horizon: flow.horizon must be"),
    ],
)
def test_bad_report_config_is_named(override, message):
    cfg = compose_config("report", [override])
    with pytest.raises(ValueError, match=re.escape(message)):
        validate(cfg)


def test_a_launcher_whose_plugin_is_missing_is_named(monkeypatch):
    cfg = compose_config("report", ["report.launcher=ray_cluster"])
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ValueError, match=r"report.launcher=ray_cluster needs ray \(pip install -e '.\[ray\]'\)"):
        validate(cfg)


def test_a_phase_is_dealt_into_balanced_multiruns_without_splitting_a_population():
    import itertools

    from pirl.report.jobs import balanced

    groups = [[[f"g{g}", f"j{j}"] for j in range(size)] for g, size in enumerate([5, 20, 5, 10, 1])]
    dealt = balanced(groups, 2)
    assert sorted(len(b) for b in dealt) == [20, 21]  # 20 | 10 + 5 + 5 + 1
    for b in dealt:  # each group's jobs all in one multirun
        assert {job[0] for job in b} & {job[0] for other in dealt if other is not b for job in other} == set()
    flat = itertools.chain.from_iterable
    assert sorted(map(tuple, flat(dealt))) == sorted(map(tuple, flat(groups)))
    assert balanced(groups[:1], 4) == [groups[0]]  # never more multiruns than groups


def test_launcher_options_need_the_population_launcher():
    cfg = compose_config("report", ["report.launcher=local"])
    with pytest.raises(ValueError, match=r"hydra.launcher.backend=ray is passed on to the sweeps' population launcher"):
        validate(cfg, ["hydra.launcher.backend=ray"])


def _three_seeds(tmp_path, *overrides: str) -> Plan:
    """A SMALL plan with three finished seeds of AP and PC on bk_colored 0.574 (AP − PC:
    +0.02, +0.02, −0.01) and none on abc."""
    plan = Plan(compose_config("report", [*SMALL, *overrides]), tmp_path / "jobs")
    for method, returns in (("ap", [-0.15, -0.16, -0.20]), ("pc", [-0.17, -0.18, -0.19])):
        for seed, paper in enumerate(returns):
            write_eval(Job(method, "bk_colored", 0.574, seed).path(plan.jobs_dir), paper, seed=seed)
    return plan


def test_differences_are_paired_by_seed(tmp_path):
    """AP − PC seed by seed on bk_colored: +0.02, +0.02, −0.01, i.e. +0.0100 ± 0.0100 over the
    3 seeds; abc has no finished seed of either: failed."""
    plan = _three_seeds(tmp_path, "experiment.differences=[[ap,pc]]")
    assert differences(plan, load_results(plan)).splitlines() == [
        "| flow | φ | actor-physicist − PC |",
        "|---|---|---|",
        "| bk_colored | 0.574 | +0.0100 ± 0.0100 (3) |",
        "| abc | 1.1 | failed |",
    ]


def test_a_method_is_held_to_the_best_of_the_others_row_by_row(tmp_path):
    """PC against the actor-physicist (the better there): −0.0100 ± 0.0100 seed by seed, within
    one combined SE (√(0.0058² + 0.0153²) = 0.0163) and, just, one paired SE."""
    from pirl.report.tables import open_questions

    plan = _three_seeds(tmp_path, "experiment.versus_best=[[pc,ap]]", "experiment.figures.wide_methods=[]")
    loaded = load_results(plan)
    assert open_questions(plan, loaded, results(loaded)).splitlines() == [
        "- PC is at least actor-physicist within one combined SE in 1 of 1 rows, within one paired SE in 1.",
        "",
        "| flow | φ | method | the best of the others | its return | method − best (paired) | combined SE |",
        "|---|---|---|---|---|---|---|",
        "| bk_colored | 0.574 | PC | actor-physicist | -0.1700 ± 0.0153 | -0.0100 ± 0.0100 | 0.0163 |",
    ]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("experiment.differences=[[ap,ap]]", "experiment.differences must hold [method, against] pairs"),
        ("experiment.versus_best=[[ap]]", "experiment.versus_best must hold [method, *others] lists"),
        (
            "experiment.differences=[[ap,optimal]]",
            "experiment.differences[] must be one of ['pc', 'ap'], got 'optimal'",
        ),
        ("experiment.figures.wide_methods=[wide]", "experiment.figures.wide_methods must be one of"),
    ],
)
def test_bad_differences_and_wide_methods_are_named(override, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        validate(compose_config("report", [*SMALL, override]))


def test_a_run_directory_with_an_equals_sign_reaches_the_jobs_quoted(tmp_path):
    """The default quick run directory (``.../quick=True``) holds an '=': the jobs' cache
    directory override is quoted, so Hydra's override grammar reads it back whole."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    jobs = tmp_path / "quick=True" / "jobs"
    plan = Plan(compose_config("report", QUICK), jobs)
    (cache,) = [o for o in plan.common_overrides(plan.cfg.experiment.methods.ap) if o.startswith("baseline.cache_dir")]
    parsed = OverridesParser.create().parse_override(cache)
    assert parsed.value() == str(jobs / "cache")
