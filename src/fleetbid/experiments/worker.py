"""Set-up of a process that trains sweep runs (a local worker, a Ray worker), before JAX loads.

- XLA on one thread: a sweep runs one run per core, and XLA's CPU backend otherwise starts a
  thread pool per process whose threads compete with the other runs' (on 2 cores, two workers
  ran about 3 busy threads each). Flags the user set in ``XLA_FLAGS`` are kept.
- A local worker ends with its parent (Linux ``PR_SET_PDEATHSIG``): a sweep killed with
  SIGTERM or SIGKILL leaves no orphan training on.

No JAX import here: it must run before JAX reads ``XLA_FLAGS``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys

#: One thread for XLA's CPU backend (Eigen intra-op pool and XLA's own).
SINGLE_THREAD_XLA = ("--xla_cpu_multi_thread_eigen=false", "intra_op_parallelism_threads=1")


def xla_flags(current: str) -> str:
    """``current`` with the one-thread flags added where it does not set them itself."""
    flags = current.split()
    for flag in SINGLE_THREAD_XLA:
        name = flag.split("=")[0]
        if not any(f.split("=")[0] == name for f in flags):
            flags.append(flag)
    return " ".join(flags)


def worker_env() -> dict[str, str]:
    """Environment variables for a worker process (Ray's ``runtime_env``)."""
    return {"XLA_FLAGS": xla_flags(os.environ.get("XLA_FLAGS", ""))}


def setup_worker() -> None:
    """``ProcessPoolExecutor`` initializer of the local backend."""
    os.environ.update(worker_env())
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL("libc.so.6", use_errno=True)
            libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
            if os.getppid() == 1:  # the parent died before the call
                os._exit(1)
