"""Subcommands of the ``pip-native`` command line, one module each (see :mod:`pip_native.cli`)."""
