"""Spread independent candidate evaluations over the machine's cores (forked worker processes).

The diagnosis evaluates every candidate effect independently of the others (screening, then the
joint fit), and each evaluation is dominated by compiled simulations that hold one core. A forked
pool shares the parent's recording, caches and compiled kernels copy-on-write, so a task is only a
closure over them; results come back pickled. Families are rebuilt in the parent from their effect
values (a family holds compiled plant objects that need not travel).

``workers``: the ``SHOULDER_ANALYSIS_WORKERS`` environment variable if set, else the number of
CPUs (at most ``MAX_WORKERS``). Serial (in-process) when one worker is asked for, when there are
fewer than two tasks, where ``fork`` is not available, or when the process runs other Python
threads (an rclpy executor, a GUI): forking a multi-threaded process is not safe.

BLAS threads (:func:`limit_blas`): the analysis parallelises over processes, and its linear
algebra is small (residual vectors of 1e5 elements against a few parameters). OpenBLAS's own
threads on top of that oversubscribe the cores: on the 2-core development machine at load 14 a
(75 x 200) @ (200 x 200) product took 60 ms with OpenBLAS's threads and 1 ms on one, and a 60 s
shoulder diagnosis spent 38 s of CPU against 20 s on one thread. So every loaded OpenBLAS is set
to ``SHOULDER_ANALYSIS_BLAS_THREADS`` threads (default 1) when the analysis starts a fit
(``identify.Scorer``), unless the user chose a count (``OPENBLAS_NUM_THREADS`` or
``OMP_NUM_THREADS`` set): the process keeps that setting.
"""
from __future__ import annotations

import ctypes
import multiprocessing
import os
import threading
from typing import Any, Callable, Sequence

__all__ = ["workers", "map_tasks", "MAX_WORKERS", "limit_blas", "set_blas_threads"]

MAX_WORKERS = 4
_TASK: Callable[[Any], Any] | None = None


def workers() -> int:
    """Worker processes to use (see the module docstring)."""
    env = os.environ.get("SHOULDER_ANALYSIS_WORKERS", "").strip()
    if env:
        return max(1, int(env))
    return max(1, min(MAX_WORKERS, os.cpu_count() or 1))


_BLAS_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                 "openblas_set_num_threads64_", "openblas_set_num_threads")
_BLAS_LIMITED = False


def set_blas_threads(n: int) -> int:
    """Set the thread count of every OpenBLAS loaded in this process (numpy's and scipy's are
    separate copies) to ``n``; returns how many were set (0 where none is found, e.g. outside
    Linux or with another BLAS)."""
    done = 0
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({ln.split()[-1] for ln in f if "openblas" in ln.lower() and ln.split()[-1].startswith("/")})
    except OSError:
        return 0
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _BLAS_SETTERS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn.restype = None
                fn(int(n))
                done += 1
                break
    return done


def limit_blas() -> None:
    """Once per process: every loaded OpenBLAS to ``SHOULDER_ANALYSIS_BLAS_THREADS`` threads
    (default 1), unless ``OPENBLAS_NUM_THREADS`` or ``OMP_NUM_THREADS`` is set (see the module
    docstring). Forked workers inherit the setting."""
    global _BLAS_LIMITED
    if _BLAS_LIMITED:
        return
    _BLAS_LIMITED = True
    if os.environ.get("OPENBLAS_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS"):
        return
    set_blas_threads(max(1, int(os.environ.get("SHOULDER_ANALYSIS_BLAS_THREADS", "1") or 1)))


def _run(item: Any) -> Any:
    assert _TASK is not None
    return _TASK(item)


def map_tasks(task: Callable[[Any], Any], items: Sequence[Any], n_workers: int | None = None) -> list[Any]:
    """``[task(x) for x in items]``, in order, over forked workers where that is safe."""
    global _TASK
    n = workers() if n_workers is None else max(1, int(n_workers))
    n = min(n, len(items))
    if n < 2 or threading.active_count() > 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [task(x) for x in items]
    _TASK = task
    try:
        with multiprocessing.get_context("fork").Pool(n) as pool:
            return pool.map(_run, list(items), chunksize=1)
    finally:
        _TASK = None


def _fork_safe() -> bool:
    return threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods()


def in_background(task: Callable[[], Any]) -> Callable[[], Any]:
    """Start ``task()`` in a forked process while the caller goes on (the two cores share the
    candidates' pool and it); returns a function that waits for and returns its result. The result
    comes back pickled; where forking is not safe (other Python threads, no fork, one worker), or
    the child fails or its result cannot be sent, ``task()`` is run in the caller when the result is
    asked for, so nothing is lost."""
    if workers() < 2 or not _fork_safe():
        return task
    ctx = multiprocessing.get_context("fork")
    recv_end, send_end = ctx.Pipe(duplex=False)

    def child() -> None:
        try:
            send_end.send(("ok", task()))
        except BaseException as exc:  # noqa: BLE001 - reported to the parent, which runs it itself
            try:
                send_end.send(("error", repr(exc)))
            except Exception:  # noqa: BLE001
                pass
        finally:
            send_end.close()

    proc = ctx.Process(target=child, daemon=True)
    proc.start()
    send_end.close()

    def result() -> Any:
        try:
            kind, value = recv_end.recv()
        except (EOFError, OSError):
            kind, value = "error", "background process ended without a result"
        finally:
            recv_end.close()
            proc.join()
        return value if kind == "ok" else task()

    return result
