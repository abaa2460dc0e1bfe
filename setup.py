"""The package list, which pyproject.toml cannot express: conf/ (at the top of the repository) ships as
memrl_trl.conf, each of its group folders as memrl_trl.conf.<group>. Everything else is in pyproject.toml."""

from setuptools import find_namespace_packages, find_packages, setup

setup(packages=[*find_packages(include=["memrl_trl", "memrl_trl.*"]), "memrl_trl.conf",
                *(f"memrl_trl.conf.{group}" for group in find_namespace_packages(where="conf"))])
