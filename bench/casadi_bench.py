"""Cost of the compiled CasADi functions of one model: per call with numpy arrays, and per state in a batch.

Run from the repository root::

    .venv/bin/python -m bench.casadi_bench [--model table6_plus] [--n 100000] [--repeats 15]

Every measurement is repeated ``--repeats`` times, the cases interleaved (one round runs each case
once) so drifts in clock speed or load spread over all of them, and the table shows medians.
"One call" rows call the compiled ``casadi.Function`` with numpy arrays and get a ``DM`` back; the
``evaluate_batch`` rows go through :func:`derive.casadi_backend.evaluate_batch` (numpy in, numpy
out, raw buffers in between), for one state and for N.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from derive import casadi_backend as cb
from derive.airframes import builtin_airframe
from derive.physics import build_model


def _per_call(fn: Callable[[], object], calls: int) -> float:
    """Seconds per call of ``fn``, averaged over ``calls`` back-to-back calls."""
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls


def _cases(name: str, n: int) -> dict[str, tuple[Callable[[], object], int, int]]:
    """Case label -> (thunk, calls per timing, states per call)."""
    model = build_model(name)
    p = np.array(builtin_airframe().values)
    x = np.zeros(model.nx)
    u = np.full(model.nu, builtin_airframe().hover_speed())
    rng = np.random.default_rng(0)
    X = rng.normal(size=(model.nx, n)) * 0.1
    U = u[:, None] + rng.normal(size=(model.nu, n))
    fns = cb.functions(name)
    if not fns.compiled:
        raise SystemExit("no C compiler: nothing compiled to measure")
    cases = {
        "f, one call": (lambda: fns.f(x, u, p), 2000, 1),
        "[A, B], one call": (lambda: fns.jacobians(x, u, p), 2000, 1),
        "RK4 step, one call": (lambda: fns.rk4(x, u, p, 0.01), 2000, 1),
        "[A_d, B_d] of RK4, one call": (lambda: fns.rk4_jacobians(x, u, p, 0.01), 2000, 1),
        "f, evaluate_batch of 1": (lambda: cb.evaluate_batch(name, "f", x, u, p), 2000, 1),
    }
    for kind, extra in (("f", ()), ("jacobians", ()), ("rk4", (0.01,))):
        cases[f"{kind}, batch of {n}"] = (
            lambda kind=kind, extra=extra: cb.evaluate_batch(name, kind, X, U, p, *extra),
            1,
            n,
        )
    return cases


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="table6_plus")
    parser.add_argument("--n", type=int, default=100_000, help="states per batch call")
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    cases = _cases(args.model, args.n)
    for thunk, _, _ in cases.values():  # warm up: load the library, build the mapped functions
        thunk()
    times: dict[str, list[float]] = {label: [] for label in cases}
    for _ in range(args.repeats):
        for label, (thunk, calls, _) in cases.items():
            times[label].append(_per_call(thunk, calls))
    library = cb.functions(args.model).library
    print(
        f"{args.model}, compiled ({' '.join(cb.CFLAGS)}) from {library.name}; medians of {args.repeats} rounds"
    )
    print(f"{'case':<34} {'per call':>12} {'per state':>12}")
    for label, (_, _, states) in cases.items():
        median = statistics.median(times[label])
        print(f"{label:<34} {median * 1e6:>9.2f} us {median / states * 1e9:>9.1f} ns")


if __name__ == "__main__":
    main()
