"""The real-world models in ``make bench``: our generated C only, every function each model has.

For each model of :data:`MODELS` (from :data:`derive.catalog.REAL_WORLD`, built with
:func:`derive.catalog.build`, sampled around its default airframe):

* the functions it has, read from the declarations (:func:`derive.functions.for_target` with the
  model), and their operation counts after CSE (the comments of the generated C), in double and float;
* ns per call of the double and float C in the harness of bench/cbench.py, every function of the
  state (:func:`bench.sources.benched`: h and output_jacobians included), each checked against
  :mod:`derive.reference` first; the mixer and the allocation, which do not depend on the state,
  are not timed, as in the base section;
* Cortex-M4F code bytes and stack of the float C at -Os and -O2 (:func:`bench.mcu.own_sizes`).

No other tool is compared here.
"""

from __future__ import annotations

import time
from pathlib import Path

from bench import cbench, mcu
from bench.sources import Impl, benched, ours_ops, trig_calls
from derive.airframes import builtin_airframe
from derive.catalog import REAL_WORLD, build, default_airframe
from derive.codegen import C_TARGETS
from derive.functions import for_target

__all__ = ["LEVELS", "MODELS", "benchmark"]

#: The real-world models of ``make bench``: lag and sensors on Euler angles and on a quaternion, and
#: DC motors on a battery (the fourth, rigid_x_real, is left out to keep the run short).
MODELS = ("table6_x_real", "quat_x_real", "quat_x_dc")
#: The optimization levels of the Cortex-M4F sizes.
LEVELS = ("-Os", "-O2")


def benchmark(name: str, out: Path, repeats: int, batch_ms: float, seed: int) -> dict:
    """Op counts, checked ns per call (double and float) and Cortex-M4F sizes of model ``name``."""
    model, airframe = build(name), default_airframe(name)
    functions, timed = for_target("c_float", model=model), benched(model)
    impls = [
        Impl(
            "ours",
            f"ours, {target.precision}",
            target.precision,
            {fn.name: f"{name}{target.suffix}_{fn.name}" for fn in timed},
        )
        for target in C_TARGETS
    ]
    started = time.perf_counter()
    library = cbench.build(model, impls, out / name, timed)
    x, u, p = cbench.sample(model, builtin_airframe(airframe), cbench.TABLE_ROWS, seed)
    harness = cbench.Harness(library, model, x, u, p, timed)
    errors = {
        f"{impl.precision}/{fn.name}": harness.check(impl, fn, cbench.CHECK_ROWS)
        for impl in impls
        for fn in timed
    }
    cases = [cbench.Case(impl, fn.name) for impl in impls for fn in timed]
    timings = harness.time(cases, repeats, batch_ms, seed)
    print(
        f"bench: {name}: {len(errors)} checked and timed in {time.perf_counter() - started:.1f} s", flush=True
    )
    return {
        "airframe": airframe,
        "dims": {"NX": model.nx, "NU": model.nu, "NP": model.npar, "NY": model.ny},
        "options": list(REAL_WORLD[name][1]),
        "functions": [fn.name for fn in functions],
        "timed": [fn.name for fn in timed],
        "ops": ours_ops(model),
        "timings": {"/".join(k[1:]): v for k, v in timings.items()},
        "errors": errors,
        "mcu": {level: mcu.own_sizes(model, functions, level, out / "mcu" / name) for level in LEVELS},
        "trig_calls": len(trig_calls(model.rhs)),
    }
