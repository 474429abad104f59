"""Packaging: every import package in the tree ships in the wheel, and the built-ins are entry points."""

import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


def _packages_on_disk() -> set[str]:
    found = set()
    for top, name in (("pyfu_registry", "pyfu_registry"), ("plugins", "pyfu_plugins")):
        for init in (REPO / top).rglob("__init__.py"):
            relative = init.parent.relative_to(REPO / top).parts
            found.add(".".join((name, *relative)))
    return found


def test_every_package_is_listed_for_the_wheel():
    """Import packages, plus the data-only ones whose files ``package-data`` ships (setuptools
    treats every folder it ships as a package and warns when one is not listed)."""
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    data_only = set(PYPROJECT["tool"]["setuptools"]["package-data"])
    assert _packages_on_disk() | data_only == listed
    for package, patterns in PYPROJECT["tool"]["setuptools"]["package-data"].items():
        top, *inner = package.split(".")
        folder = REPO.joinpath(PYPROJECT["tool"]["setuptools"]["package-dir"][top], *inner)
        assert all(list(folder.glob(pattern)) for pattern in patterns), (package, patterns)


def test_every_builtin_plugin_module_has_an_entry_point():
    declared = set(PYPROJECT["project"]["entry-points"]["pyfu.plugins"].values())
    modules = {f"pyfu_plugins.{p.parent.name}.{p.stem}" for p in (REPO / "plugins").glob("*/*.py")
               if not p.name.startswith("_")}
    assert modules == declared
