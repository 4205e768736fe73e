"""Subcommands of the ``ufsmm-sim`` CLI, one module each (see :mod:`ufsmm_sim.cli`)."""
