"""The YAML files under ``conf/`` show their group's values: each agrees with the
dataclass that is its schema, names it, and no schema shows among the options."""

import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from pirl.agents import options
from pirl.schema import GROUP_PRESETS, GROUP_SCHEMAS, compose_config, schema_name

CONF = Path(__file__).resolve().parent.parent / "conf"
OPTIONS = [(group, option, cls) for group, schemas in GROUP_SCHEMAS.items() for option, cls in schemas.items()]
FIXED = {
    "eval": options.EvalConfig,
    "collector": options.CollectorConfig,
    "optim": options.OptimConfig,
    "loss": options.LossConfig,
    "train": options.TrainConfig,
}


def _values(path: Path) -> dict:
    node = OmegaConf.to_container(OmegaConf.load(path))
    node.pop("defaults", None)
    return node


@pytest.mark.parametrize(("group", "option", "schema"), OPTIONS, ids=[f"{g}/{o}" for g, o, _ in OPTIONS])
def test_an_option_yaml_is_its_schema_with_every_default(group, option, schema):
    path = CONF / group / f"{option}.yaml"
    assert _values(path) == OmegaConf.to_container(OmegaConf.structured(schema))
    assert OmegaConf.load(path).defaults == [f"/{schema_name(group, option)}@_here_", "_self_"]


@pytest.mark.parametrize("group", FIXED)
def test_a_shared_group_yaml_is_its_dataclass_with_every_default(group):
    assert _values(CONF / group / "default.yaml") == OmegaConf.to_container(OmegaConf.structured(FIXED[group]))


def test_every_yaml_of_a_choice_group_is_a_registered_option_or_preset():
    for group, schemas in GROUP_SCHEMAS.items():
        presets = GROUP_PRESETS.get(group, {})
        assert sorted(p.stem for p in (CONF / group).glob("*.yaml")) == sorted([*schemas, *presets]), group
        for preset, option in presets.items():
            assert compose_config("train", [f"{group}={preset}"])[group].name == option
    loggers = {p.stem: _values(p) for p in (CONF / "logger").glob("*.yaml")}
    expected = {
        b: OmegaConf.to_container(OmegaConf.structured(options.LoggerConfig(b))) for b in options.LOGGER_BACKENDS
    }
    assert loggers == expected


def test_help_offers_the_options_and_no_schema():
    """In a fresh interpreter: this process's ConfigStore holds what other tests registered
    (the report's schemas), which a user's --help never sees."""
    out = subprocess.run([sys.executable, "-m", "pirl.train", "--help"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    groups = out.stdout.split("== Configuration groups ==")[1].split("== Config ==")[0]
    for group, schemas in GROUP_SCHEMAS.items():
        line = next(line for line in groups.splitlines() if line.startswith(f"{group}: "))
        assert line == f"{group}: {', '.join(sorted([*schemas, *GROUP_PRESETS.get(group, {})]))}"
    assert "schema" not in groups and "base_" not in groups
