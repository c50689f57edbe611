"""PyBullet validator of the lstp_jax surrogate (SPEC §10).

* ``robot``: the generated URDF (0.18 m disk body on TurtleBot3-Burger wheels) and its parameters;
* ``world``: a surrogate ``Scene`` rebuilt in PyBullet DIRECT mode (``BulletWorld``);
* ``lidar``: the surrogate's beams as one ``rayTestBatch`` per control step;
* ``eval``: ``python -m pybullet_check.eval CKPT`` -- SR / CR / TR / AS in both simulators;
* ``fidelity``: ``python -m pybullet_check.fidelity`` -- open-loop trajectory errors;
* ``calibrate``: ``python -m pybullet_check.calibrate`` -- fits the surrogate's actuator / slip
  parameters to PyBullet and writes ``calibrated.json``; ``calibrated_config(base)`` applies it.

See ``docs/fidelity.md`` for the measured numbers.
"""


def __getattr__(name):  # lazy, so `python -m pybullet_check.calibrate` does not import itself twice
    if name in ("calibrated_config", "load_calibration"):
        from . import calibrate
        return getattr(calibrate, name)
    raise AttributeError(f"module 'pybullet_check' has no attribute {name!r}")
