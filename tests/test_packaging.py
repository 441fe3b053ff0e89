"""The package as installed: every package of the tree is in pyproject's list, and the
configs come with it as ``pirl.conf`` (``.ci/wheel_smoke.sh`` runs a built wheel)."""

import importlib.resources
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_pyproject_lists_every_package_of_the_tree():
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    directories = {"pirl.conf": "conf", **setuptools["package-dir"]}
    listed = {directories.get(package, package.replace(".", "/")) for package in setuptools["packages"]}
    found = {str(p.parent.relative_to(ROOT)) for p in (ROOT / "pirl").rglob("__init__.py")}
    found |= {str(p.parent.relative_to(ROOT)) for p in (ROOT / "conf").rglob("__init__.py")}
    found |= {str(p.parent.relative_to(ROOT)) for p in (ROOT / "hydra_plugins").rglob("__init__.py")}
    # hydra_plugins is a namespace package, shared with Hydra's other plugins: no __init__.py
    found.add("hydra_plugins")
    assert listed == found


def test_every_yaml_config_is_package_data_of_pirl_conf():
    files = importlib.resources.files("pirl.conf")
    yaml = {str(p.relative_to(ROOT / "conf")) for p in (ROOT / "conf").rglob("*.yaml")}
    assert yaml and all(files.joinpath(name).is_file() for name in yaml)
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["pirl.conf"]
    assert all(any(Path(name).match(pattern) for pattern in patterns) for name in yaml)
