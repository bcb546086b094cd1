"""Simulate before you fly: the generated plant in closed loop, with motors, battery, wind and sensors.

One module per concept (imported on use; nothing here is loaded with :mod:`derive`):

* :mod:`derive.sim.plant`: ``n`` vehicles of a model, stepped by its compiled generated C;
* :mod:`derive.sim.library`: the model's simulation library (generated C, driver, C loop) and its
  generated controllers' numpy modules, built once and cached;
* :mod:`derive.sim.events`: the ground and the angle wrapping after every plant step, and rotor
  failures;
* :mod:`derive.sim.engines`: :func:`~derive.sim.engines.simulate`, which picks the loop:
  :mod:`derive.sim.python_loop` (any controller) or :mod:`derive.sim.c_loop` (the built-in ones,
  compiled); :mod:`derive.sim.flight` is what both share (start, recording, battery cut-off) and
  :mod:`derive.sim.loop_layout` the C loop's layouts;
* :mod:`derive.sim.control`: the controller interface and open loop; :mod:`derive.sim.cascaded_pid`
  and :mod:`derive.sim.lqr`: the generated controllers in the loop; :mod:`derive.sim.controller_config`:
  one from a scenario's table;
* :mod:`derive.sim.references`: setpoints over time (steps, pulses, ramps, waypoints);
* :mod:`derive.sim.wind`: wind profiles from their TOML tables (every profile importable from it);
* :mod:`derive.sim.wind_profiles`: the profiles' interface, constant wind, 1 - cosine gusts, sums;
* :mod:`derive.sim.dryden`: Dryden turbulence (MIL-F-8785C);
* :mod:`derive.sim.sensors`: sensors from their TOML tables and the datasheet presets (the sensor
  classes importable from it);
* :mod:`derive.sim.sensor_noise`: one sensor's noise, white noise and a bias random walk;
* :mod:`derive.sim.sensor_bank`: a flight's sensors on the model's outputs, each at its own rate;
* :mod:`derive.sim.scenario`: flights described in TOML, and the shipped ones;
* :mod:`derive.sim.variable_step`: a solve_ivp reference for the fixed-step engine;
* :mod:`derive.sim.result`, :mod:`derive.sim.record`, :mod:`derive.sim.plots`: the recorded flight,
  its CSV and figures; :mod:`derive.sim.plot_data`: what the figures show (panels of signals with
  units, the samples drawn).
"""
