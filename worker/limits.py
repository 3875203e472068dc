"""Per-job resource limits inside a worker process: a job over its memory budget fails, the worker lives on.

Memory: while a job runs, the process's address space (RLIMIT_AS) is capped at what it uses when the job
starts plus `PLANA3R_JOB_MEMORY_MB`. An allocation past the cap fails inside the job (MemoryError from
Python/numpy/Pillow, a RuntimeError from torch's allocator), which ends the job `failed` with the type
`job-memory`; the cap is lifted again after the job, and freed memory is handed back to the OS
(malloc_trim) so the next job starts from the worker's own footprint. This applies to CPU workers: a CUDA
context maps device memory into the address space, so a GPU worker is bounded by the output resolution
bound and its container's memory limit instead (docs/deployment.md).

Time: RQ's `job_timeout` (PLANA3R_JOB_TIMEOUT_S) interrupts a job that runs too long (`job-timeout`).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import resource
from collections.abc import Iterator

logger = logging.getLogger(__name__)

_OOM_MARKERS = (
    "out of memory",
    "not enough memory",
    "can't allocate memory",
    "cannot allocate memory",
    "bad_alloc",
)


def address_space_bytes() -> int:
    """The process's current virtual size (VmSize), in bytes."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise OSError("VmSize not found in /proc/self/status")


@contextlib.contextmanager
def job_memory_limit(budget_bytes: int | None) -> Iterator[int | None]:
    """Cap the address space at current + `budget_bytes` for the block (None or 0: no cap). Yields the cap."""
    if not budget_bytes:
        yield None
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = address_space_bytes() + int(budget_bytes)
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield cap
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        release_free_memory()


def release_free_memory() -> None:
    """Return freed heap pages to the OS (glibc malloc_trim; a no-op elsewhere)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def is_out_of_memory(exc: BaseException) -> bool:
    """Whether `exc` is an allocation failure (Python, numpy, Pillow or torch)."""
    if isinstance(exc, MemoryError):
        return True
    return isinstance(exc, RuntimeError) and any(m in str(exc).lower() for m in _OOM_MARKERS)
