"""The schemas of ``conf/report.yaml`` and ``conf/experiment/*.yaml``.

Hydra checks every key and type of a report's config against these dataclasses;
:func:`pirl.report.validate.validate` then checks the ranges and the cross-references.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class RowConfig:
    """One row of Table II: a flow, a gain and the paper's figures there."""

    flow: str = MISSING
    phi: float = MISSING
    paper_pc: float = MISSING
    paper_ap: float = MISSING


@dataclass
class MethodConfig:
    """A multirun of ``pirl.<entry>`` with ``overrides`` over flow × φ × seed: the rows'
    flows and gains (plus ``extra_phis``), φ set through ``phi_key`` (null: no gain,
    one job per flow and seed). ``learners`` trains all seeds and gains of a flow in
    one ``ap_paper`` job; ``checkpoint_from`` evaluates another method's actors;
    ``table`` is where its cells appear: a column of Table II (``table2``), the
    references (``references``), the regret table (``regret``: each cell's
    return_discounted against the method ``regret_against`` of the experiment, seed by
    seed) or the swarm table (``swarm``: a ``pirl.swarm`` method over its ``grid``)."""

    label: str = MISSING
    entry: str = MISSING
    overrides: list[str] = field(default_factory=list)
    phi_key: str | None = None
    extra_phis: dict[str, list[float]] = field(default_factory=dict)
    learners: bool = False
    checkpoint_from: str | None = None
    table: str = "table2"
    #: the flows (null: the rows' flows and those of ``extra_phis``)
    flows: list[str] | None = None
    #: the jobs run over the product of these keys' values on each flow, instead of over
    #: the rows' gains (``{swarm.swimmers: [1, 2, 4], swarm.cohesion: [0.0, 0.1]}``): the
    #: rows of the swarm table (``table: swarm``)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    #: at most this many of the sizes' seeds (null: all of them)
    seeds: int | None = None
    #: the training budget of its jobs at full size (null: the sizes' ``train_episodes``)
    train_episodes: int | None = None


@dataclass
class SizeConfig:
    """Seeds per cell, evaluation episodes per seed, training episodes per run,
    whether the methods' ``extra_phis`` (the references) are run, and the episode
    length T of every job (null: the flow's)."""

    seeds: int = 5
    eval_episodes: int = 1000
    train_episodes: int = 250
    ap_paper_episodes: int = 250
    extra_phis: bool = True
    horizon: float | None = None


@dataclass
class FiguresConfig:
    """Which trained runs the figures show: Fig. sep compares ``sep_methods`` at the row
    ``phi[flow]`` of every flow; Figs. return and pen_n_sep show ``flow`` at that row,
    Fig. short every row of ``flow`` (seed 0's runs); ``wide_methods`` (wider-state
    actor-physicists) join the actor-physicist in Fig. pen_n_sep and make Fig. tail at
    ``flow``'s row."""

    flow: str = "abc"
    phi: dict[str, float] = field(default_factory=lambda: {"bk_colored": 0.574, "abc": 1.1})
    sep_methods: list[str] = field(default_factory=lambda: ["ap", "a2c", "ppo"])
    wide_methods: list[str] = field(default_factory=list)
    #: Fig. hybrid_grid at ``flow``'s row (the hybrid over its window and threshold), drawn
    #: beside these methods' cells there; empty: no such figure
    hybrid_grid: list[str] = field(default_factory=list)


@dataclass
class ExperimentConfig:
    """The rows, the methods (columns) and the sizes of a report."""

    name: str = MISSING
    rows: list[RowConfig] = field(default_factory=list)
    methods: dict[str, MethodConfig] = field(default_factory=dict)
    full: SizeConfig = field(default_factory=SizeConfig)
    quick: SizeConfig = field(default_factory=SizeConfig)
    figures: FiguresConfig = field(default_factory=FiguresConfig)
    #: flows a job may run beyond the named ones: label → the flow's ``name`` and the
    #: ``flow.<key>`` values that make it (e.g. ``bk_d3: {name: bk, dim: 3}``)
    flow_variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: the method the regret table measures the others of ``table: regret`` against
    regret_against: str | None = None
    #: Table II columns compared seed by seed: ``[method, against]`` pairs, each a column of
    #: the paired differences' table (method − against, mean ± SE over the seeds both finished)
    differences: list[list[str]] = field(default_factory=list)
    #: methods held to the best of others in every Table II row: ``[method, *others]``, each
    #: a block of the table of the paper's open questions
    versus_best: list[list[str]] = field(default_factory=list)


@dataclass
class ReportSettings:
    """``quick`` shrinks every size; ``launcher`` is the ``hydra/launcher`` of the sweeps
    (``population``: a multirun's jobs that differ only in batchable keys as one
    population in one process, its groups where ``hydra.launcher.backend`` says;
    ``slurm`` and ``ray_cluster``: the population launcher on SLURM and on Ray;
    ``local``: joblib over the local cores; null: Hydra's basic launcher, one job after
    another)."""

    quick: bool = False
    launcher: str | None = "population"
    #: multiruns launched at once (each runs its jobs through the launcher)
    parallel: int = 2


@dataclass
class ReportRunConfig:
    """The schema of ``python -m pirl.report``."""

    experiment: ExperimentConfig = MISSING
    report: ReportSettings = field(default_factory=ReportSettings)
    #: torch threads of the figures' simulations (the jobs set their own)
    threads: int = 1


def register_configs() -> None:
    """Register ``experiment/base_experiment`` and ``report_schema``, which the YAML files build on."""
    cs = ConfigStore.instance()
    cs.store(group="experiment", name="base_experiment", node=ExperimentConfig)
    cs.store(name="report_schema", node=ReportRunConfig)
