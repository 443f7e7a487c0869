"""Package layout that pyproject.toml cannot say: the top-level sql/ and migrations/ folders
(the source of truth in the checkout) ship inside the wheel as the data packages collar.sql and
collar.migrations, so an installed collar reads them with importlib.resources."""

from setuptools import find_packages, setup

RESOURCES = {"collar.sql": "sql", "collar.migrations": "migrations"}

setup(packages=find_packages("src") + list(RESOURCES), package_dir={"": "src", **RESOURCES})
