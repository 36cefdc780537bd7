"""Markdown tables from benchmarks/results/*: what BENCHMARKS.md quotes.

    .venv/bin/python benchmarks/summarize.py
    .venv/bin/python benchmarks/summarize.py --runs REV   # equal-time ratios of two runs side by side

``--runs REV`` reads the results committed at git revision REV as a first run and the
working tree's as a second, and prints each method's "vs path" in both and their geometric
mean: one ladder's ratio is noisy (+-10-15% here), two independent runs halve the doubt.
"""

import argparse
import json
import math
import subprocess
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


def runs_table(rev: str) -> str:
    lines = [f"| scene | method | vs path, run 1 (`{rev}`) | vs path, run 2 | geometric mean |",
             "|---|---|---:|---:|---:|"]
    for path in sorted(RESULTS.glob("quality-*/result.json")):
        relative = path.relative_to(RESULTS.parents[1]).as_posix()
        old = subprocess.run(["git", "show", f"{rev}:{relative}"], capture_output=True, text=True,
                             cwd=RESULTS.parents[1])
        if old.returncode != 0:
            continue
        first, second = json.loads(old.stdout)["methods"], json.loads(path.read_text())["methods"]
        for name in second:
            if name not in first or not first[name]["vs_path"] or not second[name]["vs_path"]:
                continue
            a, b = first[name]["vs_path"], second[name]["vs_path"]
            lines.append(f"| {path.parent.name.removeprefix('quality-')} | {name} | {a:.2f} | {b:.2f} "
                         f"| {math.sqrt(a * b):.2f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description="Markdown tables of benchmarks/results")
    parser.add_argument("--runs", metavar="REV", help="also compare with the results committed at REV")
    args = parser.parse_args()
    if args.runs:
        print(runs_table(args.runs))
        return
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
