"""hmodquad.sim: the structure's physics, flying the compiled module runtimes.

- :mod:`hmodquad.sim.runner` runs one session (``hmodquad sim`` on the command line);
- :mod:`hmodquad.sim.cworld` and :mod:`hmodquad.sim.transport` are the fast path: physics, sensors,
  radio and every module's step in C (``sim/csrc``);
- :mod:`hmodquad.sim.physics` and :mod:`hmodquad.sim.world` are the same model in numpy, the reference
  the tests hold the C to, and :class:`~hmodquad.sim.world.Imperfections` says what differs from the model;
- :mod:`hmodquad.sim.report` writes the log, the metrics and the plots.
"""
