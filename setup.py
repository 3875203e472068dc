"""Package discovery only (metadata lives in pyproject.toml).

`ext/` holds the compiled splatting extension's sources and its Python side; it is installed as the
package `plana3r_ext`. The native code is not built here: it is compiled on first use (cached) or ahead
of time with `plana3r build-ext`.
"""

from setuptools import find_packages, setup

packages = find_packages(
    include=["plana3r_core", "plana3r_core.*", "jobs", "jobs.*", "service", "service.*", "worker", "worker.*"]
)
packages += ["plana3r_ext"] + ["plana3r_ext." + p for p in find_packages(where="ext")]
package_dir = {"plana3r_ext": "ext"}

setup(packages=packages, package_dir=package_dir)
