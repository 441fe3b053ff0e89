"""The report's config rules, all checked here before any job is launched: ranges of
the sizes and settings, the launcher's plugin, and what the methods and the figures
refer to. A broken rule raises ``ValueError`` naming the key and the value.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Sequence

from omegaconf import DictConfig

from pirl.physics.flows import flow_config
from pirl.report.plan import flow_variant, method_flows
from pirl.validation import check_choice, check_int

#: The module each launcher config needs, and the extra that installs it.
LAUNCHER_PLUGINS = {
    "basic": None,
    "population": ("hydra_plugins.pirl_population", "pirl"),
    "local": ("hydra_plugins.hydra_joblib_launcher", "sweep"),
    "joblib": ("hydra_plugins.hydra_joblib_launcher", "sweep"),
    "slurm": ("submitit", "slurm"),
    "submitit_local": ("hydra_plugins.hydra_submitit_launcher", "sweep"),
    "submitit_slurm": ("hydra_plugins.hydra_submitit_launcher", "sweep"),
    "ray_cluster": ("ray", "ray"),
}
#: The launchers that are the population launcher (and read ``hydra.launcher.*`` as it does).
POPULATION_LAUNCHERS = ("population", "slurm", "ray_cluster")
#: The engine of each of the population launcher's backends.
BACKEND_ENGINES = {"ray": ("ray", "ray"), "submitit": ("submitit", "slurm")}


def _check_installed(what: str, module: str, extra: str) -> None:
    if importlib.util.find_spec(module) is None:
        raise ValueError(
            f"{what} needs {module} (pip install -e '.[{extra}]'); or report.launcher=null for Hydra's basic launcher"
        )


def _check_launcher(launcher: str | None, options: Sequence[str] = ()) -> None:
    """The sweeps' launcher must be one of ``hydra/launcher``'s and installed, and the
    ``hydra.launcher.*`` options passed on to it the population launcher's: either
    mistake would fail every job."""
    if options and launcher not in POPULATION_LAUNCHERS:
        raise ValueError(
            f"{options[0]} is passed on to the sweeps' population launcher: report.launcher must be one of "
            f"{list(POPULATION_LAUNCHERS)}, got {launcher!r}"
        )
    if launcher is None:
        return
    if launcher not in LAUNCHER_PLUGINS:
        raise ValueError(f"report.launcher must be one of {list(LAUNCHER_PLUGINS)} or null, got {launcher!r}")
    if LAUNCHER_PLUGINS[launcher] is not None:
        _check_installed(f"report.launcher={launcher}", *LAUNCHER_PLUGINS[launcher])
    for option in options:
        key, _, value = option.partition("=")
        if key == "hydra.launcher.backend" and value in BACKEND_ENGINES:
            _check_installed(option, *BACKEND_ENGINES[value])


def _check_sizes(experiment: DictConfig, name: str) -> None:
    """``experiment.<name>``: counts in range, and a horizon every flow that a job of any method runs allows."""
    sizes = experiment[name]
    check_int(f"experiment.{name}.seeds", sizes.seeds, low=1, high=1000)
    for key in ("eval_episodes", "train_episodes", "ap_paper_episodes"):
        check_int(f"experiment.{name}.{key}", sizes[key], low=1, high=10**7)
    if sizes.horizon is not None:
        flows = {flow for m in experiment.methods for flow in method_flows(experiment, m, sizes.extra_phis)}
        for flow in sorted(flows):
            variant = flow_variant(experiment, flow)
            try:
                flow_config(variant.pop("name"), horizon=sizes.horizon, **variant)
            except ValueError as err:
                raise ValueError(f"experiment.{name}.horizon: {err}") from None


def _check_methods(experiment: DictConfig) -> None:
    """Each method's entry point and ``checkpoint_from``; Table II's PC and AP columns present."""
    for method, spec in experiment.methods.items():
        check_choice(f"experiment.methods.{method}.entry", spec.entry, ("train", "evaluate", "swarm"))
        if spec.checkpoint_from is not None and spec.checkpoint_from not in experiment.methods:
            raise ValueError(
                f"experiment.methods.{method}.checkpoint_from must be one of {list(experiment.methods)}, "
                f"got {spec.checkpoint_from!r}"
            )
        check_choice(f"experiment.methods.{method}.table", spec.table, ("table2", "references", "regret", "swarm"))
        if (spec.table == "swarm") != (spec.entry == "swarm"):
            raise ValueError(
                f"experiment.methods.{method}: the swarm table holds the pirl.swarm methods alone "
                f"(entry: swarm with table: swarm), got entry={spec.entry!r}, table={spec.table!r}"
            )
        for key, values in spec.grid.items():
            if not values or len(set(values)) != len(values):
                raise ValueError(
                    f"experiment.methods.{method}.grid.{key} must be a non-empty list of distinct values, "
                    f"got {list(values)}"
                )
        if spec.seeds is not None:
            check_int(f"experiment.methods.{method}.seeds", spec.seeds, low=1, high=1000)
        if spec.train_episodes is not None:
            check_int(f"experiment.methods.{method}.train_episodes", spec.train_episodes, low=1, high=10**7)
    regret = [m for m, spec in experiment.methods.items() if spec.table == "regret"]
    if regret and experiment.regret_against not in regret:
        raise ValueError(
            f"experiment.regret_against must be one of the regret methods {regret}, got {experiment.regret_against!r}"
        )
    for required in ("pc", "ap"):
        if required not in experiment.methods:
            raise ValueError(f"experiment.methods must include {required!r} (Table II's PC and AP columns)")


def _check_figures(experiment: DictConfig) -> None:
    """The figures' runs are jobs of the report: a row's gain per flow, methods of the experiment."""
    figures = experiment.figures
    rows = {(r.flow, float(r.phi)) for r in experiment.rows}
    for flow, phi in figures.phi.items():
        if (flow, float(phi)) not in rows:
            raise ValueError(f"experiment.figures.phi.{flow} must be the gain of one of the rows, got {phi!r}")
    check_choice("experiment.figures.flow", figures.flow, list(figures.phi))
    for key in ("sep_methods", "wide_methods", "hybrid_grid"):
        for method in figures[key]:
            check_choice(f"experiment.figures.{key}", method, list(experiment.methods))


def _check_differences(experiment: DictConfig) -> None:
    """Each compared pair is two distinct Table II columns, each ``versus_best`` entry two or
    more; wider-state methods need the actor-physicist ``ap``."""
    columns = [m for m, spec in experiment.methods.items() if spec.table == "table2"]
    for pair in experiment.differences:
        if len(pair) != 2 or pair[0] == pair[1]:
            raise ValueError(
                f"experiment.differences must hold [method, against] pairs of two methods, got {list(pair)}"
            )
        for method in pair:
            check_choice("experiment.differences[]", method, columns)
    for entry in experiment.versus_best:
        if len(entry) < 2 or len(set(entry)) != len(entry):
            raise ValueError(
                f"experiment.versus_best must hold [method, *others] lists of distinct methods, got {list(entry)}"
            )
        for method in entry:
            check_choice("experiment.versus_best[]", method, columns)
    if experiment.figures.wide_methods:
        # the wider-state agents are compared with the actor-physicist, Fig. tail's reference
        check_choice("experiment.figures.wide_methods needs the method", "ap", columns)


def validate(cfg: DictConfig, launcher_options: Sequence[str] = ()) -> None:
    """Check a report's config (``conf/report.yaml`` composed) and the ``hydra.launcher.*``
    options its sweeps get; raise ``ValueError`` naming the broken rule."""
    _check_launcher(cfg.report.launcher, launcher_options)
    check_int("report.parallel", cfg.report.parallel, low=1, high=1024)
    check_int("threads", cfg.threads, low=1, high=1024)
    for name in ("full", "quick"):
        _check_sizes(cfg.experiment, name)
    _check_methods(cfg.experiment)
    if not cfg.experiment.rows:
        raise ValueError("experiment.rows must list at least one (flow, phi) row")
    _check_figures(cfg.experiment)
    _check_differences(cfg.experiment)
