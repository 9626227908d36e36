"""The top-level ``conf/`` ships inside the wheel as ``riskcvar/conf`` (pyproject.toml holds the
rest): ``riskcvar.config.CONF_DIR`` finds it there when installed, and in the checkout when not.
``packages`` cannot both be discovered and extended by a mapped one in pyproject.toml alone."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["riskcvar*"]), "riskcvar.conf"],
    package_dir={"riskcvar.conf": "conf"},
)
