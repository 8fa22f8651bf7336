"""Diagnostic for issue 2: cost of inlining both right-hand sides into one stepping kernel.

``integrator.simulate_kernel`` inlines the rigid and the flexible right-hand side behind the runtime
``flex`` branch. This script re-jits the same kernel source twice in this process (no disk cache):
as it is, and with only the rigid right-hand side at the call site, and times 60 s of the nominal
(rigid) model on the sim_speed multisine, interleaved, best of 5. Measured 2026-12-15 on the idle
2-core VM: 30.1-30.5 ms (as is) against 17.1-17.3 ms (rigid only), i.e. 2,000x against 3,500x real
time. Landing the specialisation needs two cached module-level kernels (see the issue-2 note: a
closure factory misses numba's disk cache, a constant-flag inline body keeps the slow code).
Runs with no arguments in about 1 minute; prints the numbers.
"""
from __future__ import annotations

import inspect
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from sim_speed import multisine  # noqa: E402
from shoulder_ros.model import integrator as I  # noqa: E402
from shoulder_ros.model import layout as L  # noqa: E402
from shoulder_ros.model.config import load_model  # noqa: E402
from shoulder_ros.model.plant import Plant  # noqa: E402


def kernel(rigid_only: bool):
    """The kernel source re-jitted (uncached), optionally with only the rigid RHS inlined."""
    src = inspect.getsource(I.simulate_kernel.py_func)
    src = src[src.index("def simulate_kernel"):]
    g = dict(I.__dict__)
    if rigid_only:
        g["_rhs_inline"] = njit(error_model="numpy", inline="always")(
            lambda flex, x, u, P, tab, dx, y: I._rhs_rigid_inline(x, u, P, tab, dx, y))
    ns: dict = {}
    exec(src, g, ns)  # noqa: S102 - the package's own kernel source
    return njit(fastmath=True, error_model="numpy")(ns["simulate_kernel"])


def main() -> int:
    t = np.arange(0.0, 60.0, 1e-3)
    p = Plant(load_model("nominal"))
    x0 = p.rest_state(0.0, 0.0)
    U = p.input_rows(multisine(t), None)
    Y = np.empty((L.NY, len(t)))
    EL = p._lawson(1e-3)  # noqa: SLF001 - diagnostic
    variants = {"both RHS inlined (as shipped)": kernel(False), "rigid RHS only": kernel(True)}
    print("compiling ...", flush=True)
    for k in variants.values():
        k(x0, U[:10], 1e-3, 1, p.P, p.tab, False, p._empty_idx, p._empty_x, Y[:, :10].copy(), p._noX, EL)
    best = {n: np.inf for n in variants}
    for _ in range(5):
        for n, k in variants.items():
            c = time.process_time()
            k(x0, U, 1e-3, 1, p.P, p.tab, False, p._empty_idx, p._empty_x, Y, p._noX, EL)
            best[n] = min(best[n], time.process_time() - c)
    for n, b in best.items():
        print(f"{n:30s} 60 s of nominal in {b * 1e3:6.2f} ms CPU -> {60.0 / b:7.0f}x real time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
