"""What each knob of the relay's world guide buys per sample, one scene at a time.

Like ``guiding_gain.py`` (relative variance per sample from the frames' own statistics, no
reference needed), for the relay: an unguided frame, then one frame per configuration given
on the command line, each the relay preset (non-adaptive, last iteration only, two
collection iterations, so that the number is the guided render iteration's alone) with the
listed overrides. ``spec.FIELD=V`` sets a RenderSpec field (``max_depth``, ``rr_depth``,
``tile_size``); ``guide.NAME=V`` a WorldGuide constructor argument (``clamp_quantile``,
``shrinkage``, ``directional_shrinkage``, ``uniform_mix``); anything else a GuidingSpec field.

    .venv/bin/python benchmarks/experiments/relay_levers.py veach-ajar 1024 160x90 \\
        collect_fraction=0.5 collect_fraction=0.5,world_rr=0 collect_fraction=0.5,spec.max_depth=6

Each line prints the per-sample gain over the unguided frame *with the same spec fields* and
the wall time ratio (compiles included: a rough cost, not a throughput measurement).
"""

from __future__ import annotations

import argparse
import functools
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

from benchmarks.experiments import guiding_gain  # noqa: E402
from services.render_spec import GuidingSpec, RenderSpec  # noqa: E402
from worker.engine.guiding import world_guide  # noqa: E402


def _value(text: str, like):
    if isinstance(like, bool):
        return text.lower() in ("1", "true", "yes")
    if like is None:
        return int(text) if text.lstrip("-").isdigit() else float(text)
    return type(like)(text)


def parse(config: str) -> tuple[dict, dict, dict]:
    guiding, spec, guide = {}, {}, {}
    defaults = GuidingSpec(preset="relay")
    for item in filter(None, config.split(",")):
        key, _, text = item.partition("=")
        if key.startswith("spec."):
            spec[key[5:]] = int(text)
        elif key.startswith("guide."):
            guide[key[6:]] = float(text)
        else:
            guiding[key] = _value(text, getattr(defaults, key))
    return guiding, spec, guide


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", choices=sorted(guiding_gain.SCENES))
    parser.add_argument("spp", type=int)
    parser.add_argument("res", help="WIDTHxHEIGHT")
    parser.add_argument("configs", nargs="+", help="comma-separated overrides, see the module docstring")
    args = parser.parse_args()
    scene, _, params = guiding_gain.SCENES[args.scene]
    res = tuple(int(v) for v in args.res.split("x"))
    original_init = world_guide.WorldGuide.__init__
    baselines: dict = {}
    for config in args.configs:
        guiding, spec, guide = parse(config)
        guiding_gain.RenderSpec = functools.partial(RenderSpec, **spec)
        key = tuple(sorted(spec.items()))
        if key not in baselines:
            world_guide.WorldGuide.__init__ = original_init
            baselines[key] = guiding_gain.measure(scene, res, params, args.spp, GuidingSpec(enabled=False))
            print(f"unguided {dict(key) or ''}: relvar per sample {baselines[key]['relvar_last']:.4g}", flush=True)
        base = baselines[key]
        world_guide.WorldGuide.__init__ = functools.partialmethod(original_init, **guide)
        full = {"preset": "relay", "adaptive": False, "combine": "last", "collect_iterations": 2, **guiding}
        row = guiding_gain.measure(scene, res, params, args.spp, GuidingSpec(**full))
        print(f"{config:60s} gain per sample {base['relvar_last'] / row['relvar_last']:.3f} "
              f"time {row['seconds'] / base['seconds']:.2f}x", flush=True)
    world_guide.WorldGuide.__init__ = original_init


if __name__ == "__main__":
    main()
