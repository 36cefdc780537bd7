"""``pssfarm bench zero-radiance``: the paper's Table 1 for one scene.

At each spp budget (collection + rendering, 64 ... 4096 by default) one frame is
rendered unguided and one guided, both in the paper's protocol (no NEE at the first
vertex, NEE from the second on). The zero-radiance path ratio is the paper's:
full paths that bring back nothing plus occluded NEE sub-paths, over all full paths
and NEE sub-paths. Reported: the rendering (final) iteration of the guided frame,
the whole unguided frame (its only iteration), and for context the guided frame's
first collection iteration (still uniform: it should match unguided). Each is the
sample-weighted mean over the 16x16 guiding regions
(:func:`bench.metrics.region_ratio`).
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

from bench import metrics
from bench.frames import BenchError, base_spec, machine_info, open_renderer, render_frame

SCHEMA = "pssfarm.bench.zero_radiance/1"
DEFAULT_SPP = (64, 128, 256, 512, 1024, 2048, 4096)

# Guo et al. 2018, Table 1, the Ajar door scene (pbrt, 800x450, 16x16 tiles), in percent.
PAPER_AJAR_PT = {64: 96.58, 128: 96.58, 256: 96.59, 512: 96.59, 1024: 96.58, 2048: 96.58, 4096: 96.59}
PAPER_AJAR_OURS = {64: 94.70, 128: 93.68, 256: 92.37, 512: 90.72, 1024: 88.71, 2048: 86.50, 4096: 84.26}


def run_zero_radiance(scene: str | Path, *, spp_list: list[int], resolution: tuple[int, int] | None,
                      params: dict[str, str], max_depth: int | None, variant: str = "llvm_ad_rgb",
                      threads: int = 0, tile_size: int = 64, progress=None) -> dict:
    """Render the table; returns the JSON-ready result."""
    if not spp_list or min(spp_list) < 1:
        raise BenchError("--spp-list needs positive sample counts, e.g. --spp-list 64,128,256")
    base = base_spec(resolution, max_depth, tile_size)
    specs = {
        "unguided": base.model_copy(update={"integrator": "pss_guided",
                                            "guiding": base.guiding.model_copy(update={"enabled": False,
                                                                                       "nee_first_bounce": False})}),
        "guided": base.model_copy(update={"integrator": "pss_guided",
                                          "guiding": base.guiding.model_copy(update={"nee_first_bounce": False})}),
    }
    renderers = {name: open_renderer(scene, spec, params, variant, threads) for name, spec in specs.items()}
    any_renderer = renderers["guided"]
    overall = progress.add_task("zero-radiance table", total=2 * len(spp_list)) if progress is not None else None
    rows = []
    for spp in spp_list:
        row: dict = {"spp": int(spp)}
        for name, renderer in renderers.items():
            frame = render_frame(renderer, spp, (f"bench-zero-radiance/{name}/{spp}", 0), progress, f"{name} {spp} spp")
            row[name] = metrics.region_ratio(frame.results)
            row[f"{name}_zero_path"] = metrics.region_ratio(frame.results, "zero_path_ratio")
            row[f"{name}_time_s"] = frame.wall_s
            if name == "guided":
                row["guided_first_iteration"] = metrics.region_ratio(frame.results, which="first")
            if overall is not None:
                progress.advance(overall)
        if row["unguided"] and row["guided"] is not None:
            row["reduction"] = 1.0 - row["guided"] / row["unguided"]  # the paper's "reduced by x%" (relative)
        row["paper_ajar_pt"] = PAPER_AJAR_PT.get(int(spp))
        row["paper_ajar_ours"] = PAPER_AJAR_OURS.get(int(spp))
        rows.append(row)
    if overall is not None:
        progress.remove_task(overall)
    return {
        "schema": SCHEMA, "scene": str(scene), "params": params,
        "resolution": [any_renderer.width, any_renderer.height], "max_depth": any_renderer.max_depth,
        "protocol": "paper: NEE off at the first vertex; guided = GuidingSpec defaults",
        "guiding": specs["guided"].guiding.model_dump(mode="json"),
        "machine": machine_info(variant, threads),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "rows": rows,
    }


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.2f}%"


def markdown_table(result: dict) -> str:
    """The table as markdown, with the paper's Ajar numbers beside it (percent)."""
    w, h = result["resolution"]
    lines = [
        f"Zero-radiance path ratio, {result['scene']} at {w}x{h}, max_depth {result['max_depth']}, "
        "paper protocol (no NEE at the first vertex).",
        "Ours: pssfarm (pss_guided); paper: Guo et al. 2018 Table 1, Ajar scene (pbrt, 800x450), "
        "for comparison of the trend.",
        "",
        "| spp | unguided (PT) | guided (ours) | guided, 1st collection iteration | relative reduction "
        "| paper Ajar PT | paper Ajar ours |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in result["rows"]:
        paper_pt = "" if row["paper_ajar_pt"] is None else f"{row['paper_ajar_pt']:.2f}%"
        paper_ours = "" if row["paper_ajar_ours"] is None else f"{row['paper_ajar_ours']:.2f}%"
        reduction = _pct(row.get("reduction"))
        lines.append(f"| {row['spp']} | {_pct(row['unguided'])} | {_pct(row['guided'])} | "
                     f"{_pct(row.get('guided_first_iteration'))} | {reduction} | {paper_pt} | {paper_ours} |")
    return "\n".join(lines) + "\n"
