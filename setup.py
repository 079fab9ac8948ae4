"""Packaging beyond pyproject.toml: ship the top-level config/ and dbc/ folders as package data.

The two folders stay where people edit them; they are mapped onto the package names
``brdct_hil._defaults.config`` (with its sub-folders) and ``brdct_hil._defaults.dbc`` so a wheel
carries them without a second copy in the tree (read by ``brdct_hil/resources.py``).
"""

from pathlib import Path

from setuptools import find_packages, setup

HERE = Path(__file__).resolve().parent
DATA = {"config": ["*.yaml", "*.md"], "dbc": ["*.dbc"]}

package_dir = {"": "."}
package_data = {}
data_packages = []
for folder, patterns in DATA.items():
    for sub in [HERE / folder, *sorted(p for p in (HERE / folder).rglob("*") if p.is_dir())]:
        rel = sub.relative_to(HERE)
        if "__pycache__" in rel.parts:
            continue
        name = "brdct_hil._defaults." + ".".join(rel.parts)
        package_dir[name] = str(rel)
        package_data[name] = patterns
        data_packages.append(name)

setup(
    packages=find_packages(include=["brdct_hil*", "sim_ecu*"]) + data_packages,
    package_dir=package_dir,
    package_data={"brdct_hil": ["py.typed"], **package_data},
)
