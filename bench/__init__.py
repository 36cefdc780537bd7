"""The benchmarks behind ``pssfarm bench``: one module per benchmark.

* :mod:`.reference`     high-spp references with Mitsuba's native ``path``, cached on disk
* :mod:`.quality`       equal-time error of path / unguided / guided (spp ladder, see BENCHMARKS.md)
* :mod:`.zero_radiance` the paper's Table 1: zero-radiance path ratio against spp
* :mod:`.throughput`    samples per second, tree-work share, kernels compiled, farm overhead
* :mod:`.metrics`       relMSE / MSE / MAPE (tev's epsilon), curve interpolation, region statistics
* :mod:`.frames`        the compared methods and whole-frame renders through the tile runner
* :mod:`.plots`         convergence and comparison figures (matplotlib, Agg)

The modules take plain arguments and return JSON-ready dicts; the typer commands in
``cli.bench`` only parse options, draw progress and print tables.
Mitsuba is imported inside the functions, as everywhere in the CLI.
"""
