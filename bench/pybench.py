"""Python-side timings: per call on CPython, numpy / CasADi batches, whole trajectories.

Every group of cases is timed interleaved (each repeat runs every case once, in a fresh random
order) and reported as medians. Per-call cases cycle through 64 precomputed inputs, each
implementation given its natural argument types (lists for ours and lambdify, numpy arrays for
CasADi and SymForce).

SymForce's Python backend lives in .venv-bench only; bench/run.py runs this module there as::

    .venv-bench/bin/python -m bench.pybench SYMFORCE_MANIFEST MODEL INPUTS.npz REPEATS

which times SymForce's Python beside our generated Python in that one process and prints JSON.
"""

from __future__ import annotations

import importlib.util
import json
import random
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
N_INPUTS = 64

__all__ = ["interleaved", "load_module", "per_call_cases"]


def load_module(path: Path | str, name: str):
    """Import a Python file by path (the generated modules are not a package)."""
    spec = importlib.util.spec_from_file_location(name, str(path))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def interleaved(cases: dict[str, tuple[Callable[[], object], int]], repeats: int, seed: int = 0) -> dict:
    """Seconds per call of each case: ``cases[label] = (run, calls)``, ``run()`` making ``calls`` calls.

    Returns label -> {"median", "q1", "q3"} in seconds per call.
    """
    rng = random.Random(seed)
    labels = list(cases)
    for label in labels:  # warm up
        cases[label][0]()
    samples: dict[str, list[float]] = {label: [] for label in labels}
    for _ in range(repeats):
        rng.shuffle(labels)
        for label in labels:
            run, calls = cases[label]
            start = time.perf_counter()
            run()
            samples[label].append((time.perf_counter() - start) / calls)
    out = {}
    for label, s in samples.items():
        q1, q3 = np.percentile(s, [25, 75])
        out[label] = {"median": statistics.median(s), "q1": float(q1), "q3": float(q3)}
    return out


def cycling(fn: Callable, inputs: list[tuple], calls: int) -> Callable[[], None]:
    """A thunk calling ``fn(*args)`` ``calls`` times, cycling through ``inputs``."""
    order = [inputs[i % len(inputs)] for i in range(calls)]

    def run() -> None:
        for args in order:
            fn(*args)

    return run


def as_lists(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> list[tuple]:
    return [(list(map(float, x[i])), list(map(float, u[i])), list(map(float, p[i]))) for i in range(N_INPUTS)]


def as_arrays(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> list[tuple]:
    return [(np.array(x[i]), np.array(u[i]), np.array(p[i])) for i in range(N_INPUTS)]


def per_call_cases(generated, x, u, p, calls: int) -> dict:
    """Our generated Python (``generated``: the imported module): f, jacobians, rk4 per call."""
    lists = as_lists(x, u, p)
    dt = 1e-3
    return {
        ("ours", "f"): (cycling(generated.f, lists, calls), calls),
        ("ours", "jacobians"): (cycling(generated.jacobians, lists, calls), calls),
        ("ours", "rk4"): (cycling(lambda a, b, c: generated.rk4(a, b, c, dt), lists, calls), calls),
    }


def _symforce_main(argv: list[str]) -> int:
    """Our generated Python beside SymForce's Python backend, in .venv-bench; JSON on stdout."""
    manifest_path, model, inputs_path, repeats = argv[0], argv[1], argv[2], int(argv[3])
    entry = json.loads(Path(manifest_path).read_text(encoding="utf-8"))["models"][model]
    data = np.load(inputs_path)
    x, u, p = data["x"], data["u"], data["p"]
    ours = load_module(ROOT / "generated" / "python" / f"{model}.py", f"ours_{model}")
    sf = {
        k: getattr(load_module(v["file"], f"sf_{model}_{k}"), v["function"])
        for k, v in entry["python"].items()
    }
    arrays = as_arrays(x, u, p)
    # Same numbers first: SymForce's f, A, B against ours at every input used.
    for (xl, ul, pl), (xa, ua, pa) in zip(as_lists(x, u, p), arrays):
        f_ours, (A_ours, B_ours) = np.array(ours.f(xl, ul, pl)), ours.jacobians(xl, ul, pl)
        f_sf, (A_sf, B_sf) = np.ravel(sf["f"](xa, ua, pa)), sf["jacobians"](xa, ua, pa)
        for what, a, b in (("f", f_ours, f_sf), ("A", np.array(A_ours), A_sf), ("B", np.array(B_ours), B_sf)):
            scale = np.abs(a) + np.max(np.abs(a))
            if not np.all(np.abs(a - b) <= 1e-9 * np.where(scale > 0, scale, 1.0)):
                print(json.dumps({"error": f"SymForce Python {what} of {model} disagrees with ours"}))
                return 1
    calls = 2000
    cases = per_call_cases(ours, x, u, p, calls)
    del cases[("ours", "rk4")]
    cases[("symforce", "f")] = (cycling(sf["f"], arrays, calls), calls)
    cases[("symforce", "jacobians")] = (cycling(sf["jacobians"], arrays, calls), calls)
    result = interleaved({f"{k[0]}/{k[1]}": v for k, v in cases.items()}, repeats, seed=3)
    print(json.dumps({"python": sys.version.split()[0], "results": result}))
    return 0


if __name__ == "__main__":
    sys.exit(_symforce_main(sys.argv[1:]))
