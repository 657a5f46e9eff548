"""Package discovery, the one thing pyproject.toml cannot say: every package under toolchain/ is
found, and the two data folders join it as toolchain._templates and toolchain._datasets."""

from setuptools import find_packages, setup

setup(packages=find_packages(include=["toolchain", "toolchain.*"]) + ["toolchain._templates", "toolchain._datasets"])
