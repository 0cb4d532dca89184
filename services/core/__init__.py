"""The pure maths of zentrack, vectorised over N robots (arrays of shape (N,)).

No transport and no clock: it takes arrays and parameters and returns arrays,
and the time is always passed in. The one file it reads is a trajectory's
(``paths``, through ``schemas.trajectory``), when a robot's path is one. The
services, the offline simulator, the log tools and the tests all call it
directly.

* the paper's terms: ``error_posture`` (eqs. 2-3), ``shunting`` (eq. 14), ``landing_curve`` (eqs. 13, 17),
  ``control`` (eqs. 15-19), ``robot_model`` (eqs. 5, 6, 9-11), ``braking`` (the safe stop), ``angles``;
* the paths: ``reference_path`` (lines and circles, one arc), ``route`` (routes and trajectories, arcs end to
  end), ``paths`` (every robot's, whatever its kind);
* runs: ``simulation`` (the offline closed loop), ``pairing`` (which reference goes with an odometry),
  ``run_record`` (a run rebuilt from its messages), ``run_tally`` (its metrics kept as they come),
  ``metrics``;
* ``baselines``: the laws of ``zentrack compare`` and their closed loop.
"""
