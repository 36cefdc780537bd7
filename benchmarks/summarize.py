"""Markdown tables from benchmarks/results/*: what BENCHMARKS.md quotes.

    .venv/bin/python benchmarks/summarize.py
"""

import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def quality_table(path: Path) -> str:
    doc = json.loads(path.read_text())
    ref = doc["reference"]
    lines = [f"**{Path(doc['scene']).parent.name}** at {doc['resolution'][0]}x{doc['resolution'][1]}, "
             f"T = {doc['seconds']:g} s, reference {ref['spp']} spp (its own noise: relMSE about "
             f"{ref['noise_relmse']:.3g}), max_depth {doc['max_depth']}",
             "",
             "| method | spp | time s | relMSE | relMSE@T | MAPE | zero-radiance | vs path |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, m in doc["methods"].items():
        zr = "n/a" if m["zero_radiance_ratio"] is None else f"{100 * m['zero_radiance_ratio']:.2f}%"
        lines.append(f"| {name} | {m['spp']} | {m['time_s']:.2f} | {m['relmse']:.4g} | {m['relmse_at_budget']:.4g} "
                     f"| {m['mape']:.3f} | {zr} | {m['vs_path']:.2f} |")
    return "\n".join(lines)


def gain_table(path: Path) -> str:
    doc = json.loads(path.read_text())
    configs = list(doc["configs"])
    lines = [f"**per-sample gain** at {doc['spp']} spp (unguided relative variance per sample / guided "
             "render iteration's; in brackets: the guided frame's time / the unguided frame's)", "",
             "| scene | unguided relvar | " + " | ".join(configs) + " |",
             "|---|---:|" + "---:|" * len(configs)]
    for scene, rows in doc["results"].items():
        cells = [f"{rows[c]['gain_per_sample']:.2f} ({rows[c]['seconds_vs_unguided']:.2f}x)" for c in configs]
        lines.append(f"| {scene} | {rows['unguided']['relvar_last']:.4g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    for path in sorted(RESULTS.glob("quality-*/result.json")):
        print(quality_table(path), end="\n\n")
    for path in sorted(RESULTS.glob("throughput-*/throughput.json")):
        doc = json.loads(path.read_text())
        print(f"**throughput** {Path(doc['scene']).parent.name} {doc['resolution'][0]}x{doc['resolution'][1]}, "
              f"{doc['spp']} spp, median of {doc['repeats']} warm frames\n")
        print("| method | Msamples/s | vs path | tree share | kernel share | kernels 1st / warm |")
        print("|---|---:|---:|---:|---:|---:|")
        for name, m in doc["methods"].items():
            print(f"| {name} | {m['samples_per_s'] / 1e6:.3f} | {m['vs_path']:.3f} | {100 * m['tree_share']:.1f}% "
                  f"| {100 * m['kernel_share']:.1f}% | {m['kernels_compiled_first']} / {m['kernels_compiled_warm']} |")
        print()
    for path in sorted(RESULTS.glob("guiding-gain/guiding_gain.json")):
        print(gain_table(path), end="\n\n")


if __name__ == "__main__":
    main()
