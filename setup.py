"""Package discovery only (metadata lives in pyproject.toml).

`ext/` holds the compiled splatting extension's sources and its Python side; it is installed as the
package `plana3r_ext`. The native code is not built here: it is compiled on first use (cached), ahead of
time with `plana3r build-ext`, or by `make install`.

Data folders (`ext/csrc`, `plana3r_core/weights`, `service/static/...`) are listed as packages of their own
(namespace packages, found by `find_namespace_packages`) with all their files as package data: setuptools
treats every importable folder as a package, and one it was not told about gives a "Package would be
ignored" warning per folder.
"""

from setuptools import find_namespace_packages, setup

TOP = ["plana3r_cli", "plana3r_core", "jobs", "service", "worker", "bench"]
DATA = ("plana3r_ext.csrc", "plana3r_core.weights", "service.static")  # and the folders below service/static


def _is_code(p: str) -> bool:
    return "__pycache__" not in p.split(".")


packages = find_namespace_packages(include=[x for t in TOP for x in (t, t + ".*")])
packages += ["plana3r_ext"] + ["plana3r_ext." + p for p in find_namespace_packages(where="ext")]
packages = sorted(p for p in set(packages) if _is_code(p))
package_dir = {"plana3r_ext": "ext"}
package_data = {p: ["*"] for p in packages if p in DATA or p.startswith("service.static.")}

setup(packages=packages, package_dir=package_dir, package_data=package_data)
