"""Which loop flies a flight: :func:`simulate`, the one entry point of the closed loop.

Two engines fly the same loop (:mod:`derive.sim.python_loop` states it): the Python loop, which
flies any controller, wind profile and sensor bank, and the C loop (:mod:`derive.sim.c_loop`),
which flies the built-in ones and is hundreds of times faster. Both call the same generated plant
and controllers; ``engine="auto"`` takes the C loop whenever it applies.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from derive.sim import c_loop, python_loop
from derive.sim.plant import Plant
from derive.sim.record import Recorder
from derive.sim.result import Result

__all__ = ["ENGINES", "simulate", "takes"]

#: ``simulate(engine=...)``: ``"auto"`` (the C loop when it applies), ``"python"``, ``"c"``.
ENGINES = ("auto", "python", "c")


def takes(engine: str, plant: Plant, controller: object, wind: object = None, sensors: object = None) -> bool:
    """Whether ``simulate(engine=engine)`` runs on the C loop.

    Raises
    ------
    ValueError
        For an unknown engine, or ``engine="c"`` with a flight the C loop cannot fly (the message
        says why).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine: {engine!r} is not one of {', '.join(map(repr, ENGINES))}")
    if engine == "python":
        return False
    why = c_loop.unsupported(plant, controller, wind, sensors)
    if why is not None and engine == "c":
        raise ValueError(f"engine='c': {why}; use engine='python' (or 'auto', which falls back to it)")
    return why is None


def simulate(
    plant: Plant,
    x0: Sequence[float] | np.ndarray,
    controller,
    duration: float,
    *,
    reference: Callable[[float], Mapping[str, float | np.ndarray]] | None = None,
    wind=None,
    sensors=None,
    record_rate: float | None = None,
    progress: bool | None = None,
    label: str = "",
    seed: int = 0,
    engine: str = "auto",
    recorder: Recorder | None = None,
    estimator=None,
) -> Result:
    """Fly ``plant.n`` vehicles from ``x0`` for ``duration`` seconds under ``controller``.

    Parameters
    ----------
    plant : the compiled plant (model, parameters, step, limits, events).
    x0 : (nx,) or (n, nx) initial state.
    controller : an object with ``rate`` (Hz), ``reset(plant)`` and ``update(t, signals, reference)``
        returning the commands (n, len(plant.command_names)); see :mod:`derive.sim.control`.
    duration : seconds of flight.
    reference : ``t -> {axis: setpoint}`` (a :class:`derive.sim.references.Setpoints`), or None.
    wind : a wind profile (``reset(n, seed)``, ``update(t, position) -> (n, 3)``), or None: still air.
    sensors : a :class:`derive.sim.sensors.SensorBank` over the model's outputs, or None: ideal.
    record_rate : samples per second kept in the result (default: the controller's rate); a whole
        divisor of the controller's rate.
    progress : show a progress bar (None: only when the run looks longer than two seconds).
    label : the progress bar's text.
    seed : the wind's random streams (the sensors carry their own seed).
    engine : ``"python"`` (:mod:`derive.sim.python_loop`), ``"c"`` (the same loop compiled, :mod:`derive.sim.c_loop`: the
        built-in controllers, wind profiles and sensors; an error otherwise) or ``"auto"`` (the C
        loop when it applies).
    recorder : where the samples go as the flight goes (:class:`derive.sim.record.Recorder`: kept
        whole, a bounded digest, a CSV file streamed); None: a new one that keeps them all.
    estimator : a :class:`derive.sim.estimator.Estimator` the controller reads the state from, or
        None: the true state. Only the Python loop flies one (``engine="c"`` refuses it).
    """
    arguments = {"reference": reference, "wind": wind, "sensors": sensors, "record_rate": record_rate,
                 "progress": progress, "label": label, "seed": seed, "recorder": recorder}  # fmt: skip
    if estimator is not None:
        if engine == "c":
            raise ValueError("engine='c': the C loop flies no estimator; use engine='python' (or 'auto')")
        takes(engine, plant, controller, wind, sensors)  # the engine's name checked
        return python_loop.fly(plant, x0, controller, duration, **arguments, estimator=estimator)
    loop = c_loop if takes(engine, plant, controller, wind, sensors) else python_loop
    return loop.fly(plant, x0, controller, duration, **arguments)
