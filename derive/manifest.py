"""The literal list of everything ``make derive`` writes, built from the models and the airframe."""

from __future__ import annotations

import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor

from derive import codegen, controllers, docs
from derive.airframes import Airframe, builtin_airframe
from derive.catalog import ALL_MODELS, build, default_airframe
from derive.controllers import codegen as controller_codegen
from derive.estimator import codegen as ekf_codegen
from derive.model import Model
from derive.render import Output

__all__ = ["all_outputs", "outputs_for"]


def all_outputs(
    airframe: Airframe | None = None, names: tuple[str, ...] = ALL_MODELS, jobs: int = 1
) -> list[Output]:
    """Render every generated file of the built-in models ``names`` in memory (nothing is written here).

    With ``airframe`` None each model takes its own default airframe (:func:`derive.catalog.default_airframe`).
    """
    return outputs_for([build(name) for name in names], airframe, jobs)


def outputs_for(models: list[Model], airframe: Airframe | None = None, jobs: int = 1) -> list[Output]:
    """Every generated file of ``models`` (any, custom combinations too) with ``airframe``'s defaults
    (None: each built-in model's own default airframe, the default airframe for any other).

    ``jobs`` > 1 renders the models' C and Python in that many forked processes (where fork is
    available and this process runs one thread only, as the command line does; one process otherwise).
    Each model's files depend on that model alone, so the result is the same, byte for byte and in
    the same order, whatever ``jobs`` is.
    """
    frames = {m.name: airframe or builtin_airframe(default_airframe(m)) for m in models}
    for model in models:  # an AirframeError naming the missing section before anything is rendered
        frames[model.name].values_for(model.params)
    work = [(model, frames[model.name]) for model in models]

    def equations() -> Output:
        return docs.equations_document(models, airframe or builtin_airframe(), frames)

    if jobs > 1 and len(work) > 1 and _can_fork():
        document, per_model = _in_processes(work, jobs, equations)
    else:
        document, per_model = equations(), [_model_outputs(*w) for w in work]
    return [document, *(o for outputs in per_model for o in outputs), *codegen.build_fragments(_units(models))]


def _units(models: list[Model]) -> list[str]:
    """The C units the build fragments list: each model, then each of its controllers, then the EKFs."""
    return ([m.name for m in models] + [s.prefix for m in models for s in controllers.systems(m)]
            + [f"{m.name}_ekf{'_bias' * b}" for m in models for b in ekf_codegen.variants(m)])  # fmt: skip


def _model_outputs(model: Model, frame: Airframe) -> list[Output]:
    """The plant's C and Python, then each of its controllers' (:func:`derive.controllers.systems`), then
    its EKF's, for a model with sensor outputs (:mod:`derive.estimator`)."""
    outputs = codegen.c_outputs(model, frame) + codegen.python_outputs(model, frame)
    for system in controllers.systems(model):
        outputs += controller_codegen.c_outputs(system, f"{model.name}.h") + controller_codegen.python_outputs(system)
    for biases in ekf_codegen.variants(model):  # the EKF, and the one estimating the sensor biases
        outputs += ekf_codegen.c_outputs(model, biases) + ekf_codegen.python_outputs(model, biases)
    return outputs


_WORK: list[tuple[Model, Airframe]] = []  # what the forked processes of _in_processes render


def _render(index: int) -> list[Output]:
    return _model_outputs(*_WORK[index])


def _in_processes(work, jobs, meanwhile):
    """Each model's outputs rendered in ``jobs`` forked processes (they inherit ``work`` as built
    here; only the rendered text comes back), the largest models first, while this process runs
    ``meanwhile()``. Returns (what ``meanwhile`` returned, the outputs in ``work``'s order). A model
    that fails raises here as it would in one process (the first failing model in ``work``'s order);
    a renderer that dies raises BrokenProcessPool."""
    global _WORK
    _WORK = work
    order = sorted(range(len(work)), key=lambda i: -_size(work[i][0]))
    try:
        with ProcessPoolExecutor(min(jobs, len(work)), mp_context=multiprocessing.get_context("fork")) as pool:
            futures = {i: pool.submit(_render, i) for i in order}
            first = meanwhile()
            return first, [futures[i].result() for i in range(len(work))]
    finally:
        _WORK = []


def _can_fork() -> bool:
    """Fork copies only the calling thread: safe where no other thread could hold a lock."""
    return "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1


def _size(model: Model) -> int:
    """A rough measure of how long a model takes to render: the operations in its f."""
    return sum(e.count_ops() for e in model.rhs)
