"""The ``pssfarm`` command line: local rendering, benchmarks, the farm's processes and jobs.

``cli.main`` holds the typer app; ``cli.render``, ``cli.bench`` and ``cli.farm`` register their
commands on it; ``cli.parsing`` turns option strings into values; ``cli.demo`` is ``make demo``.
"""
