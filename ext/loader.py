"""Build and load the native rasterizer on first use, cached per user and keyed by a hash of the sources.

Nothing here runs at import.  `load()` compiles `csrc/` with `torch.utils.cpp_extension.load` into
`<cache>/plana3r_ext_<hash>/` (cache = $PLANA3R_EXT_CACHE, else $XDG_CACHE_HOME/plana3r/ext, else
~/.cache/plana3r/ext), loads the shared library (which registers the `torch.ops.plana3r` ops) and attaches
autograd.  A later process with unchanged sources, flags and torch finds the library and only loads it,
straight with `torch.ops.load_library` when `<name>.so` is there and no build holds the folder's lock: the
cache key already covers everything the binary depends on.  Neither that path nor a CPU-only torch imports
`torch.utils.cpp_extension` (~180 ms of CPU, which a one-shot `plana3r reconstruct` paid inside its first
render, the `scale` step).
A failed build raises `ExtensionBuildError` and the failure is cached for the life of the process, so a
broken toolchain fails fast instead of recompiling on every call.

One build serves every entry point (`plana3r serve`'s workers, `plana3r reconstruct`, `build-ext`, the
tests): the build always runs the `ninja` pinned in the project's dependencies (the pip package's binary),
never whichever `ninja` comes first on PATH. Two ninja versions write incompatible `.ninja_log` files, and a
ninja that cannot read the log rebuilds everything: that is how a worker started by `make serve` (PATH
without `.venv/bin`: Debian's ninja 1.11) and a `plana3r reconstruct` from an activated venv (ninja 1.13)
rebuilt each other's extension in the same cache folder.  The cache key also covers the absolute paths the
build file names (the checkout's sources, torch, the Python headers), so two checkouts or venvs sharing
one cache each keep their own build instead of rebuilding each other's.

CUDA sources are compiled in when torch itself has CUDA and a CUDA toolkit is found (set
PLANA3R_EXT_CUDA=0 to force a CPU-only build).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from plana3r_ext.isa import isa_cflags

logger = logging.getLogger(__name__)

CSRC = Path(__file__).resolve().parent / "csrc"
CPU_SOURCES = ("ops.cpp", "rasterize_cpu.cpp")
CUDA_SOURCES = ("rasterize_cuda.cu",)
HEADERS = ("rasterize.h", "rasterize_math.h")
CFLAGS = ("-O3", "-DNDEBUG", "-fopenmp", "-ffp-contract=off")
LDFLAGS = ("-fopenmp",)
CUDA_CFLAGS = ("-O3", "-DNDEBUG", "-DPLANA3R_WITH_CUDA", "--expt-relaxed-constexpr")


class ExtensionBuildError(RuntimeError):
    """The native extension could not be built or loaded (the message says why and where)."""


@dataclass(frozen=True)
class BuildInfo:
    """Where the loaded extension lives and what it was built with."""

    name: str
    directory: Path
    with_cuda: bool
    seconds: float  # time spent in this process building/loading
    source_hash: str
    compiled: bool = False  # this process compiled (part of) the library; False = loaded a cached build


_lock = threading.Lock()
_info: BuildInfo | None = None
_error: ExtensionBuildError | None = None


def cache_root() -> Path:
    if os.environ.get("PLANA3R_EXT_CACHE"):
        return Path(os.environ["PLANA3R_EXT_CACHE"])
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "plana3r" / "ext"


def wants_cuda() -> bool:
    """Compile the CUDA backend: torch has CUDA, a toolkit is found, and PLANA3R_EXT_CUDA is not 0."""
    if os.environ.get("PLANA3R_EXT_CUDA", "").strip() == "0":
        return False
    import torch

    if torch.version.cuda is None:  # a CPU-only torch: no need to import cpp_extension to find a toolkit
        return False
    from torch.utils.cpp_extension import CUDA_HOME

    return CUDA_HOME is not None


def source_hash(with_cuda: bool) -> str:
    """Hash of everything that determines the binary and its build commands: sources, flags, torch and Python
    versions, and the folders the build file names (sources, torch, Python headers, compiler)."""
    import sysconfig

    import torch

    h = hashlib.sha256()
    files = CPU_SOURCES + HEADERS + (CUDA_SOURCES if with_cuda else ())
    for name in files:
        h.update(name.encode())
        h.update((CSRC / name).read_bytes())
    # torch writes these absolute paths into build.ninja; two checkouts (or venvs) sharing one cache folder
    # would otherwise rewrite each other's build file and recompile in turn
    where = [str(CSRC), str(Path(torch.__file__).resolve().parent), sysconfig.get_paths()["include"]]
    extras = [
        torch.__version__,
        sys.version,
        str(with_cuda),
        *CFLAGS,
        *isa_cflags(),
        *LDFLAGS,
        *where,
        os.environ.get("CXX", ""),
    ]
    if with_cuda:
        extras += [*CUDA_CFLAGS, os.environ.get("TORCH_CUDA_ARCH_LIST", "")]
    h.update("\0".join(extras).encode())
    return h.hexdigest()


@contextlib.contextmanager
def _pinned_ninja() -> Iterator[None]:
    """PATH with the pinned ninja first, for the duration of a build (torch runs `ninja` from PATH)."""
    try:
        import ninja  # the pip package (pyproject pins it)

        bin_dir = ninja.BIN_DIR
    except (ImportError, AttributeError):
        logger.warning("the ninja package is not installed; building with the ninja on PATH")
        yield
        return
    old = os.environ.get("PATH")
    os.environ["PATH"] = os.pathsep.join([bin_dir, *([old] if old else [])])
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("PATH", None)
        else:
            os.environ["PATH"] = old


def _library_stamp(directory: Path, name: str) -> tuple[int, int] | None:
    """(mtime_ns, size) of the built library, None if there is none: tells a rebuild from a load."""
    so = directory / f"{name}.so"
    if not so.is_file():
        return None
    st = so.stat()
    return st.st_mtime_ns, st.st_size


def load(verbose: bool = False) -> BuildInfo:
    """Build (if needed) and load the native op, attach autograd; raise ExtensionBuildError on failure."""
    global _info, _error
    with _lock:
        if _info is not None:
            return _info
        if _error is not None:
            raise _error
        try:
            _info = _build_and_load(verbose)
        except ExtensionBuildError as e:
            _error = e
            raise
        except Exception as e:  # compiler/linker/loader errors come in many types
            _error = ExtensionBuildError(f"building the plana3r native extension failed: {e}")
            raise _error from e
        return _info


def _load_cached(directory: Path, name: str, with_cuda: bool, digest: str) -> BuildInfo | None:
    """Load a finished build of this cache key directly; None when there is none (or it does not load: the
    caller then builds, as on a first run)."""
    import torch

    so = directory / f"{name}.so"
    if not so.is_file() or (directory / "lock").exists():  # no build yet, or one in progress
        return None
    start = time.perf_counter()
    try:
        torch.ops.load_library(str(so))
    except OSError as e:
        logger.warning("the cached build %s did not load (%s); building it again", so, e)
        return None
    if not hasattr(torch.ops.plana3r, "rasterize_fwd"):
        return None
    from plana3r_ext import ops

    ops.register_autograd()
    seconds = time.perf_counter() - start
    logger.info("plana3r native extension loaded (cached build) in %.1f s (%s)", seconds, directory)
    return BuildInfo(name=name, directory=directory, with_cuda=with_cuda, seconds=seconds, source_hash=digest)


def _build_and_load(verbose: bool) -> BuildInfo:
    import torch

    with_cuda = wants_cuda()
    digest = source_hash(with_cuda)
    name = f"plana3r_ext_{digest[:16]}"
    directory = cache_root() / name
    directory.mkdir(parents=True, exist_ok=True)
    cached = _load_cached(directory, name, with_cuda, digest)
    if cached is not None:
        return cached
    from torch.utils import cpp_extension

    sources = [str(CSRC / s) for s in CPU_SOURCES + (CUDA_SOURCES if with_cuda else ())]
    before = _library_stamp(directory, name)
    if before is None:
        logger.info("compiling the plana3r native extension into %s (takes about a minute)", directory)
    start = time.perf_counter()
    try:
        with _pinned_ninja():
            cpp_extension.load(
                name=name,
                sources=sources,
                extra_cflags=[*CFLAGS, *isa_cflags()] + (["-DPLANA3R_WITH_CUDA"] if with_cuda else []),
                extra_cuda_cflags=list(CUDA_CFLAGS) if with_cuda else None,
                extra_ldflags=list(LDFLAGS),
                extra_include_paths=[str(CSRC)],
                build_directory=str(directory),
                with_cuda=with_cuda,
                is_python_module=False,
                verbose=verbose,
            )
    except Exception as e:
        raise ExtensionBuildError(
            f"building the plana3r native extension failed (build folder {directory}; run "
            f"`plana3r build-ext --verbose` for the full compiler output): {e}"
        ) from e
    if not hasattr(torch.ops.plana3r, "rasterize_fwd"):
        raise ExtensionBuildError(f"{directory}: the library loaded but did not register torch.ops.plana3r")
    from plana3r_ext import ops

    ops.register_autograd()
    seconds = time.perf_counter() - start
    compiled = _library_stamp(directory, name) != before
    verb = "compiled" if compiled else "loaded (cached build)"
    logger.info("plana3r native extension %s in %.1f s (%s)", verb, seconds, directory)
    return BuildInfo(
        name=name,
        directory=directory,
        with_cuda=with_cuda,
        seconds=seconds,
        source_hash=digest,
        compiled=compiled,
    )
