"""The jobs a report needs: one :class:`Job` per method, flow, gain and seed, where each
lands under ``<run dir>/jobs/``, and the overrides of the multirun that runs a group of them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig

from pirl.schema import override, override_value


def phi_str(phi: float) -> str:
    """φ as it appears in overrides and job directory names (Hydra prints floats so)."""
    return repr(float(phi))


@dataclass
class Job:
    """One Hydra job of a method's multirun."""

    method: str
    flow: str
    phi: float | None
    seed: int
    #: the job's point of its method's ``grid``: (key, value) pairs, in the grid's order
    point: tuple[tuple[str, Any], ...] = ()

    def path(self, jobs_dir: Path) -> Path:
        """``<jobs_dir>/<method>/<flow>/[phi_<φ>/][<key>_<value>/…]seed_<s>``, the job's Hydra
        output directory (a grid key by its last part: ``swarm.swimmers`` as ``swimmers``)."""
        phi = "" if self.phi is None else f"phi_{phi_str(self.phi)}/"
        point = "".join(f"{key.rpartition('.')[2]}_{value}/" for key, value in self.point)
        return jobs_dir / self.method / self.flow / f"{phi}{point}seed_{self.seed}"

    @property
    def cell(self) -> tuple[str, Any]:
        """The key of the job's cell: (flow, φ), or (flow, its grid point) for a grid method."""
        return (self.flow, self.point if self.point else self.phi)


def method_flows(experiment: DictConfig, method: str, extra_phis: bool) -> list[str]:
    """The flows a method's jobs run: its own ``flows``, else the rows' flows and, with
    ``extra_phis``, those of its extra gains."""
    spec = experiment.methods[method]
    if spec.flows:
        return list(spec.flows)
    rows = [r.flow for r in experiment.rows]
    return list(dict.fromkeys([*rows, *(spec.extra_phis if extra_phis else ())]))


def flow_variant(experiment: DictConfig, flow: str) -> dict:
    """The flow ``flow`` of a job as its name and its keys: ``experiment.flow_variants``'
    entry, or the flow of that name as it is."""
    return dict(experiment.flow_variants.get(flow) or {"name": flow})


def flow_overrides(experiment: DictConfig, flow: str) -> list[str]:
    """The overrides that make the flow ``flow`` of a job (:func:`flow_variant`)."""
    variant = flow_variant(experiment, flow)
    return [f"flow={variant.pop('name')}", *(f"flow.{key}={value}" for key, value in variant.items())]


@dataclass
class Plan:
    """The jobs a report needs, and how to launch each method's sweep."""

    cfg: DictConfig
    jobs_dir: Path
    #: ``hydra.launcher.*`` overrides every multirun gets (the report's own, passed on)
    launcher_options: tuple[str, ...] = ()

    @property
    def sizes(self) -> DictConfig:
        """The experiment's ``quick`` sizes under ``report.quick``, else its ``full`` ones."""
        return self.cfg.experiment.quick if self.cfg.report.quick else self.cfg.experiment.full

    @property
    def seeds(self) -> list[int]:
        """The seeds of every cell: 0, 1, …"""
        return list(range(self.sizes.seeds))

    def row_phis(self, flow: str) -> list[float]:
        """The gains of the rows of ``flow``, in order."""
        return [float(r.phi) for r in self.cfg.experiment.rows if r.flow == flow]

    @property
    def flows(self) -> list[str]:
        """The rows' flows, in order."""
        return list(dict.fromkeys(r.flow for r in self.cfg.experiment.rows))

    def extra_phis(self, method: str) -> dict[str, list[float]]:
        """The method's gains beyond the rows' per flow (none where the sizes skip them)."""
        return dict(self.cfg.experiment.methods[method].extra_phis) if self.sizes.extra_phis else {}

    def method_flows(self, method: str) -> list[str]:
        """:func:`method_flows` at these sizes."""
        return method_flows(self.cfg.experiment, method, extra_phis=self.sizes.extra_phis)

    @property
    def regret_flows(self) -> list[str]:
        """The flows of the regret table's methods (``table: regret``), in order."""
        methods = self.cfg.experiment.methods
        return list(dict.fromkeys(f for m in methods if methods[m].table == "regret" for f in self.method_flows(m)))

    def phis(self, method: str, flow: str) -> list[float | None]:
        """The gains of a method on a flow (``[None]`` for a method without ``phi_key``)."""
        if self.cfg.experiment.methods[method].phi_key is None:
            return [None]
        return sorted(set(self.row_phis(flow)) | {float(p) for p in self.extra_phis(method).get(flow, [])})

    def method_seeds(self, method: str) -> list[int]:
        """The seeds of a method's cells: the sizes' (at most its own ``seeds`` of them)."""
        limit = self.cfg.experiment.methods[method].seeds
        return self.seeds if limit is None else self.seeds[:limit]

    def points(self, method: str) -> list[tuple[tuple[str, Any], ...]]:
        """The points of a method's ``grid`` (its keys' values, the first key slowest); ``[()]`` without one."""
        grid = self.cfg.experiment.methods[method].grid
        return [tuple(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]

    def jobs(self, method: str) -> list[Job]:
        """Every job of a method (one per flow for ``learners``: all seeds and gains in one)."""
        if self.cfg.experiment.methods[method].learners:
            return [Job(method, flow, None, 0) for flow in self.method_flows(method)]
        return [
            Job(method, flow, phi, seed, point)
            for flow in self.method_flows(method)
            for phi in self.phis(method, flow)
            for point in self.points(method)
            for seed in self.method_seeds(method)
        ]

    def train_episodes(self, spec: DictConfig) -> int:
        """The training budget of the method ``spec``'s jobs at the report's sizes."""
        if spec.train_episodes is not None and not self.cfg.report.quick:
            return spec.train_episodes
        return self.sizes.ap_paper_episodes if spec.learners else self.sizes.train_episodes

    def common_overrides(self, spec: DictConfig) -> list[str]:
        """The overrides every job of the method ``spec`` shares: sizes, logger, cache."""
        out = [f"eval.episodes={self.sizes.eval_episodes}", "logger=none"]
        if self.sizes.horizon is not None:
            out.append(f"flow.horizon={self.sizes.horizon}")
        if spec.entry in ("train", "swarm"):
            out.append(f"train.episodes={self.train_episodes(spec)}")
        if spec.entry != "swarm" and not any(o in ("baseline=critic", "baseline=none") for o in spec.overrides):
            # quoted: a run directory such as the default quick=True holds an '='
            out.append(override("baseline.cache_dir", str(self.jobs_dir / "cache")))
        return out

    def launcher_overrides(self) -> list[str]:
        """The launcher of every multirun (``report.launcher``; null: Hydra's basic one) and its options."""
        return (
            []
            if not self.cfg.report.launcher
            else [f"hydra/launcher={self.cfg.report.launcher}", *self.launcher_options]
        )

    def job_overrides(self, job: Job) -> list[str]:
        """The overrides of one job (a ``learners`` method's: all the flow's row gains and
        seeds), into its directory :meth:`Job.path` under the sweep directory ``jobs_dir``."""
        spec = self.cfg.experiment.methods[job.method]
        subdir = job.path(self.jobs_dir).relative_to(self.jobs_dir)
        out = [*flow_overrides(self.cfg.experiment, job.flow), *spec.overrides, *self.common_overrides(spec)]
        out.append(f"hydra.sweep.subdir={subdir}")
        if spec.learners:
            phi_list = ",".join(phi_str(p) for p in self.row_phis(job.flow))
            return [*out, f"agent.learners={self.sizes.seeds}", f"agent.phis=[{phi_list}]"]
        out.append(f"seed={job.seed}")
        out += [f"{key}={override_value(value)}" for key, value in job.point]
        if job.phi is not None:
            out.append(f"{spec.phi_key}={phi_str(job.phi)}")
        if spec.checkpoint_from:
            source = Job(spec.checkpoint_from, job.flow, job.phi, job.seed).path(self.jobs_dir)
            out.append(f"agent.checkpoint={source / 'checkpoint.pt'}")
        return out
