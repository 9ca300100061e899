"""The ``h2h`` command line: a thin layer over library calls (see :mod:`h2h.cli.main`)."""
