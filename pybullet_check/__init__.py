"""PyBullet validator of the lstp_jax surrogate (SPEC §10).

* ``robot``: the generated URDF (0.18 m disk body on TurtleBot3-Burger wheels) and its parameters;
* ``world``: a surrogate ``Scene`` rebuilt in PyBullet DIRECT mode (``BulletWorld``);
* ``lidar``: the surrogate's beams as one ``rayTestBatch`` per control step;
* ``eval``: ``python -m pybullet_check.eval CKPT`` -- SR / CR / TR / AS in both simulators;
* ``rollout``: open-loop command sequences, PyBullet and surrogate rollouts, pose errors (shared
  by ``fidelity`` and ``calibrate``);
* ``fidelity``: ``python -m pybullet_check.fidelity`` -- open-loop trajectory errors;
* ``calibrate``: ``python -m pybullet_check.calibrate`` -- fits the surrogate's actuator / slip
  parameters to PyBullet and writes ``calibrated.json``; ``calibrate.calibrated_config(base)`` applies it.

See ``docs/fidelity.md`` for the measured numbers.
"""

