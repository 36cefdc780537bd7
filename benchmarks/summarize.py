"""Markdown tables from benchmarks/results/*: what BENCHMARKS.md quotes.

    .venv/bin/python benchmarks/summarize.py                      # every table, printed
    .venv/bin/python benchmarks/summarize.py --runs REV           # equal-time ratios of two runs side by side
    .venv/bin/python benchmarks/summarize.py --block NAME         # one generated block, printed
    .venv/bin/python benchmarks/summarize.py --write BENCHMARKS.md  # rewrite the generated blocks in place
    .venv/bin/python benchmarks/summarize.py --check BENCHMARKS.md  # exit 1 naming every stale block

``--runs REV`` reads the results committed at git revision REV as a first run and the
working tree's as a second, and prints each method's "vs path" in both and their geometric
mean: one ladder's ratio is noisy (+-10-15% here), two independent runs halve the doubt.

A generated block is the text between ``<!-- summarize:NAME -->`` and ``<!-- /summarize:NAME -->``
on lines of their own; ``BLOCKS`` names what each one is made from, so a table in the document
is the committed result files' and cannot drift from them (tests/test_docs.py runs ``--check``).
"""

import argparse
import json
import math
import re
import statistics
import subprocess
import sys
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


def throughput_table(path: Path) -> str:
    doc = json.loads(path.read_text())
    lines = [f"**throughput** {Path(doc['scene']).parent.name} {doc['resolution'][0]}x{doc['resolution'][1]}, "
             f"{doc['spp']} spp, median of {doc['repeats']} warm frames", "",
             "| method | Msamples/s | vs path | tree share | kernel share | kernels 1st / warm |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, m in doc["methods"].items():
        lines.append(f"| {name} | {m['samples_per_s'] / 1e6:.3f} | {m['vs_path']:.3f} | {100 * m['tree_share']:.1f}% "
                     f"| {100 * m['kernel_share']:.1f}% | {m['kernels_compiled_first']} / {m['kernels_compiled_warm']} |")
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


# --- the blocks BENCHMARKS.md embeds ------------------------------------------------------------

#: The methods of the committed quality ladders, in column order, with their column titles.
TREE_METHODS = {"unguided": "unguided", "guided": "paper", "unguided_nonee1": "unguided, no NEE 1st",
                "guided_nonee1": "paper, no NEE 1st", "guided_all": "paper, combine all",
                "guided_best": "1st bounce, thr. 512", "farm": "farm"}


def trees_equal_time() -> str:
    """One row per committed quality ladder: each method's equal-time ratio to Mitsuba's path."""
    lines = ["| scene | res | T s | ref spp | " + " | ".join(TREE_METHODS.values()) + " |",
             "|---|---|---:|---:|" + "---:|" * len(TREE_METHODS)]
    for path in sorted(RESULTS.glob("quality-*/result.json")):
        doc = json.loads(path.read_text())
        cells = []
        for name in TREE_METHODS:
            m = doc["methods"].get(name)
            cells.append("" if m is None or m["vs_path"] is None else f"{m['vs_path']:.2f}")
        w, h = doc["resolution"]
        lines.append(f"| {Path(doc['scene']).parent.name} | {w}x{h} | {doc['seconds']:g} | {doc['reference']['spp']} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def trees_gain() -> str:
    path = RESULTS / "guiding-gain" / "guiding_gain.json"
    doc = json.loads(path.read_text())
    configs = list(doc["configs"])
    lines = ["| scene | unguided relvar | " + " | ".join(configs) + " |",
             "|---|---:|" + "---:|" * len(configs)]
    for scene, rows in doc["results"].items():
        cells = [f"{rows[c]['gain_per_sample']:.2f} ({rows[c]['seconds_vs_unguided']:.2f}x)" for c in configs]
        lines.append(f"| {scene} | {rows['unguided']['relvar_last']:.4g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _pct(value) -> str:
    return "n/a" if value is None else f"{100 * value:.2f}%"


def trees_zero_radiance() -> str:
    doc = json.loads((RESULTS / "zero-radiance-veach-ajar" / "zero_radiance.json").read_text())
    lines = ["| spp | unguided | guided (paper) | guided, 1st collection iteration | reduction "
             "| paper's Ajar PT | paper's Ajar guided |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for row in doc["rows"]:
        paper = ["" if row[k] is None else f"{row[k]:.2f}%" for k in ("paper_ajar_pt", "paper_ajar_ours")]
        lines.append(f"| {row['spp']} | {_pct(row['unguided'])} | {_pct(row['guided'])} | "
                     f"{_pct(row.get('guided_first_iteration'))} | {_pct(row.get('reduction'))} | "
                     f"{paper[0]} | {paper[1]} |")
    return "\n".join(lines)


def kernel_recorded() -> str:
    """every_scene_recorded.json: per scene, both kernels recorded, unguided pss_guided over path."""
    doc = json.loads((RESULTS / "every_scene_recorded.json").read_text())
    rows = [(r["scene"], "yes" if r["path_recorded"] and r["unguided_recorded"] else "**no**", r["ratio"])
            for r in doc["rows"]]
    half = (len(rows) + 1) // 2
    lines = ["| scene | recorded | unguided / path | | scene | recorded | unguided / path |",
             "|---|---|---:|---|---|---|---:|"]
    for i in range(half):
        left = rows[i]
        right = rows[i + half] if i + half < len(rows) else ("", "", None)
        lines.append(f"| {left[0]} | {left[1]} | {left[2]:.2f} | | {right[0]} | {right[1]} | "
                     + ("" if right[2] is None else f"{right[2]:.2f}") + " |")
    ratios = [r[2] for r in rows]
    args = doc["args"]
    lines += ["", f"{len(rows)} scenes at {args['res']}, {args['spp']} spp, median of {args['repeats']} warm "
                  f"frames each: samples per second {min(ratios):.2f}-{max(ratios):.2f}x `path`'s, "
                  f"{sum(r[1] == 'yes' for r in rows)} of {len(rows)} scenes recorded."]
    return "\n".join(lines)


def vertex_cost() -> str:
    """vertex_cost.json: the guided kernel's time per path vertex over path's, per scene, two scenes a row."""
    doc = json.loads((RESULTS / "vertex_cost.json").read_text())
    rows = [(r["scene"], f"{r['time_ratio']:.2f}", f"{r['vertex_ratio']:.2f}", f"{r['vertex_cost']:.2f}")
            for r in doc["rows"]]
    half = (len(rows) + 1) // 2
    lines = ["| scene | time ratio | vertex ratio | per vertex | | scene | time ratio | vertex ratio | per vertex |",
             "|---|---:|---:|---:|---|---|---:|---:|---:|"]
    for i in range(half):
        right = rows[i + half] if i + half < len(rows) else ("", "", "", "")
        lines.append("| " + " | ".join(rows[i]) + " | | " + " | ".join(right) + " |")
    costs = [r["vertex_cost"] for r in doc["rows"]]
    args = doc["args"]
    lines += ["", f"Per vertex: median **{statistics.median(costs):.2f}**, range {min(costs):.2f}-{max(costs):.2f} "
                  f"({len(costs)} scenes at {args['res']}, {args['spp']} spp, {args['repeats']} timed repeats)."]
    return "\n".join(lines)


def farm_speed() -> str:
    doc = json.loads((RESULTS / "farm-speed" / "farm_speed.json").read_text())
    lines = ["| configuration | local s | farm s | ratio |", "|---|---:|---:|---:|"]
    for name, r in doc["rows"].items():
        local = f"{r['local_s']:.2f}" if "local_s" in r else ""
        if "ratio" in r:
            ratio = f"{r['ratio']:.2f}x local"
        else:
            ratio = f"{r['speedup_vs_one_worker']:.2f}x faster than one 1-thread worker"
        lines.append(f"| {name} | {local} | {r['farm_s']:.2f} | {ratio} |")
    w, h = doc["resolution"]
    lines += ["", f"{Path(doc['scene']).parent.name} {w}x{h}, {doc['spp']} spp, {doc['tiles']} tiles, "
                  f"{doc['cpus']} cores."]
    return "\n".join(lines)


def default_vs_path() -> str:
    """default-vs-path/*/result.json (benchmarks/run_default.sh): per scene the default preset's
    equal-time ratio to Mitsuba's path, median and range over the seeds, trimmed and with the
    reference's noise out, and what the frame rendered as."""
    lines = ["| scene | film | renders as | vs `path` (range) | trimmed (range) | noise out | seeds below 0.8 |",
             "|---|---|---|---:|---:|---:|---:|"]
    docs = [json.loads(path.read_text()) for path in sorted(RESULTS.glob("default-vs-path/*/result.json"))]
    for doc in docs:
        m = doc["methods"]["relay"]
        w, h = doc["resolution"]
        below = sum(seed["vs_path"] < 0.8 for seed in m["seeds"])
        f = {key: "n/a" if m.get(key) is None else f"{m[key]:.2f}" for key in
             ("vs_path_median", "vs_path_min", "vs_path_max", "vs_path_trimmed_median", "vs_path_trimmed_min",
              "vs_path_trimmed_max", "vs_path_noise_subtracted_median")}
        lines.append(f"| {Path(doc['scene']).parent.name} | {w}x{h} | {m.get('renders_as') or 'n/a'} "
                     f"| **{f['vs_path_median']}** ({f['vs_path_min']}-{f['vs_path_max']}) "
                     f"| {f['vs_path_trimmed_median']} ({f['vs_path_trimmed_min']}-{f['vs_path_trimmed_max']}) "
                     f"| {f['vs_path_noise_subtracted_median']} | {below} of {len(m['seeds'])} |")
    if docs:
        seconds = sorted({doc["seconds"] for doc in docs})
        refs = sorted({doc["reference"]["spp"] for doc in docs})
        medians = [doc["methods"]["relay"]["vs_path_median"] for doc in docs]
        lines += ["", f"{len(docs)} scenes, {', '.join(f'{v:g}' for v in seconds)} s a method, "
                      f"{len(docs[0]['methods']['relay']['seeds'])} seeds, references of "
                      f"{', '.join(str(v) for v in refs)} spp: medians {min(medians):.2f}-{max(medians):.2f}, "
                      f"{sum(v >= 0.95 for v in medians)} of {len(docs)} at 0.95 or more."]
    return "\n".join(lines)


def protocol_null() -> str:
    """protocol-null/*/result.json (``METHODS=path,relay,path_again benchmarks/run_default.sh``): the
    default's ratio to path beside path_again's, path with its own seeds: the run's null."""
    lines = ["| scene | renders as | the default vs `path` (range) | `path_again` vs `path` (range): the null |",
             "|---|---|---:|---:|"]
    docs = [json.loads(path.read_text()) for path in sorted(RESULTS.glob("protocol-null/*/result.json"))]
    for doc in docs:
        relay, again = doc["methods"]["relay"], doc["methods"]["path_again"]
        lines.append(f"| {Path(doc['scene']).parent.name} | {relay.get('renders_as') or 'n/a'} "
                     f"| **{relay['vs_path_median']:.2f}** ({relay['vs_path_min']:.2f}-{relay['vs_path_max']:.2f}) "
                     f"| {again['vs_path_median']:.2f} ({again['vs_path_min']:.2f}-{again['vs_path_max']:.2f}) |")
    if docs:
        lines += ["", f"{doc['seconds']:g} s a method, {len(docs[0]['methods']['relay']['seeds'])} seeds, "
                      f"{docs[0]['reference']['spp']}-spp references, odd seeds in the reverse order."]
    return "\n".join(lines)


def queue_scale() -> str:
    """queue-scale/queue.json (pssfarm bench queue): per number of simulated workers, tiles per
    second, claim latency, Redis's and the clients' CPU per tile, the exactly-once check."""
    doc = json.loads((RESULTS / "queue-scale" / "queue.json").read_text())
    lines = ["| workers (processes) | tiles/s | claim p50 / p99 ms | Redis CPU per tile | its one-core ceiling "
             "| clients' CPU per tile | exactly once |", "|---|---:|---:|---:|---:|---:|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['workers']} ({r['processes']}) | **{r['tiles_per_s']:.0f}** "
                     f"| {r['claim_p50_ms']:.1f} / {r['claim_p99_ms']:.0f} | {r['redis_cpu_us']:.0f} us "
                     f"| {r['redis_ceiling_tiles_per_s']:.0f} tiles/s | {r['client_cpu_us']:.0f} us "
                     f"| {'yes' if r['exactly_once']['ok'] else 'NO'} |")
    p = doc["protocol"]
    lines += ["", f"{p['seconds']:g}-s windows after {p['warmup_s']:g} s, {p['result_bytes']}-byte results, "
                  f"Redis {doc['rows'][0]['redis_version']}, {doc['machine']['cpus']} cores shared by Redis and the clients."]
    return "\n".join(lines)


def learning_scaling() -> str:
    """learning-scaling/learning_scaling.json and critical_path.json (benchmarks/experiments/learning_scaling.py,
    critical_path.py): one frame on one and two workers, best round, and the model's predictions."""
    folder = RESULTS / "learning-scaling"
    doc = json.loads((folder / "learning_scaling.json").read_text())
    paths = json.loads((folder / "critical_path.json").read_text())
    code = next(iter(paths))
    results = {name.split("/", 1)[1]: entry for name, entry in doc["results"].items() if name.startswith(code + "/")}

    def best(name):
        index = min(range(len(results[name]["seconds"])), key=results[name]["seconds"].__getitem__)
        return results[name]["seconds"][index], results[name]["tasks"][index]

    lines = ["| one-thread workers | the default (relay) | its learning pass | the farm preset (learns nothing) | model |",
             "|---:|---:|---:|---:|---:|"]
    for workers in ("1", "2"):
        default, tasks = best(f"default/{workers}")
        farm, _ = best(f"farm/{workers}")
        speed = "" if workers == "1" else f" ({best('default/1')[0] / default:.2f}x)"
        farm_speed = "" if workers == "1" else f" ({best('farm/1')[0] / farm:.2f}x)"
        learning = tasks.get("guide_ready_s") or tasks["learning_s"]  # (until the guide is merged)
        lines.append(f"| {workers} | **{default:.2f} s**{speed} | {learning:.2f} s | {farm:.2f} s{farm_speed} "
                     f"| {paths[code]['measured_vs_model'][workers]['model_s']:.2f} s |")
    t1 = best("default/1")[0]
    predicted = ", ".join(f"{n}: {t1 / s:.1f}x" for n, s in paths[code]["predicted_s"].items())
    w, h = doc["job"]["resolution"]
    medians = {name: statistics.median(entry["seconds"]) for name, entry in doc["results"].items()}
    others = [f"`{name.split('/')[0]}` {medians[name]:.2f} / {medians[name[:-1] + '2']:.2f} s "
              f"({medians[name] / medians[name[:-1] + '2']:.2f}x)"
              for name in doc["results"] if name.endswith("/default/1") and not name.startswith(code + "/")
              and name[:-1] + "2" in medians]
    lines += ["", f"door-gap {w}x{h}, {doc['job']['spp']} spp, best of {len(results['default/1']['seconds'])} rounds, "
                  f"{doc['cpus']} cores; median round on one / two workers {medians[code + '/default/1']:.2f} / "
                  f"{medians[code + '/default/2']:.2f} s ({medians[code + '/default/1'] / medians[code + '/default/2']:.2f}x)"
                  + (f", in the same run {', '.join(others)}" if others else "")
                  + f"; the model's speed-up on N machines: {predicted}."]
    return "\n".join(lines)


#: Block name -> (the result files it reads, relative to benchmarks/results, and its maker).
BLOCKS = {
    "trees-equal-time": ("quality-*/result.json", trees_equal_time),
    "trees-gain": ("guiding-gain/guiding_gain.json", trees_gain),
    "trees-zero-radiance": ("zero-radiance-veach-ajar/zero_radiance.json", trees_zero_radiance),
    "kernel-recorded": ("every_scene_recorded.json", kernel_recorded),
    "vertex-cost": ("vertex_cost.json", vertex_cost),
    "farm-speed": ("farm-speed/farm_speed.json", farm_speed),
    "default-vs-path": ("default-vs-path/*/result.json", default_vs_path),
    "protocol-null": ("protocol-null/*/result.json", protocol_null),
    "queue-scale": ("queue-scale/queue.json", queue_scale),
    "learning-scaling": ("learning-scaling/*.json", learning_scaling),
}

BLOCK = re.compile(r"^<!-- summarize:(?P<name>[\w-]+) -->\n(?P<body>.*?)^<!-- /summarize:(?P=name) -->$",
                   re.DOTALL | re.MULTILINE)
OPENING = re.compile(r"^<!-- summarize:([\w-]+) -->$", re.MULTILINE)


def render_blocks(text: str) -> tuple[str, list[str]]:
    """``text`` with every generated block made afresh, and the names of the blocks that changed.

    Raises ValueError for a block of an unknown name or an opening marker without its closing one."""
    found = [m.group("name") for m in BLOCK.finditer(text)]
    unclosed = sorted(set(OPENING.findall(text)) - set(found))
    if unclosed:
        raise ValueError(f"no closing <!-- /summarize:NAME --> for: {', '.join(unclosed)}")
    unknown = sorted(set(found) - set(BLOCKS))
    if unknown:
        raise ValueError(f"unknown block(s) {', '.join(unknown)}; known: {', '.join(BLOCKS)}")
    stale = []

    def fresh(match: re.Match) -> str:
        name = match.group("name")
        body = BLOCKS[name][1]() + "\n"
        if body != match.group("body"):
            stale.append(name)
        return f"<!-- summarize:{name} -->\n{body}<!-- /summarize:{name} -->"

    return BLOCK.sub(fresh, text), stale


def main() -> int:
    parser = argparse.ArgumentParser(description="Markdown tables of benchmarks/results")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--runs", metavar="REV", help="also compare with the results committed at REV")
    group.add_argument("--block", metavar="NAME", choices=sorted(BLOCKS), help="print one generated block")
    group.add_argument("--write", metavar="FILE", type=Path, help="rewrite FILE's generated blocks in place")
    group.add_argument("--check", metavar="FILE", type=Path,
                       help="exit 1 if any generated block of FILE differs from the committed results")
    args = parser.parse_args()
    if args.runs:
        print(runs_table(args.runs))
        return 0
    if args.block:
        print(BLOCKS[args.block][1]())
        return 0
    if args.write or args.check:
        path = args.write or args.check
        text = path.read_text()
        try:
            new, stale = render_blocks(text)
        except ValueError as error:
            print(f"{path}: {error}", file=sys.stderr)
            return 2
        if args.check:
            if stale:
                print(f"{path}: stale generated block(s): {', '.join(stale)} (from benchmarks/results/"
                      f"{', '.join(BLOCKS[n][0] for n in stale)}); run "
                      f"`.venv/bin/python benchmarks/summarize.py --write {path}`", file=sys.stderr)
                return 1
            print(f"{path}: {len(BLOCK.findall(text))} generated block(s) up to date")
            return 0
        if new != text:
            path.write_text(new)
        print(f"{path}: rewrote {', '.join(stale) or 'nothing (all up to date)'}")
        return 0
    for path in sorted(RESULTS.glob("quality-*/result.json")):
        print(quality_table(path), end="\n\n")
    for path in sorted(RESULTS.glob("throughput-*/throughput.json")):
        print(throughput_table(path), end="\n\n")
    for path in sorted(RESULTS.glob("guiding-gain/guiding_gain.json")):
        print(gain_table(path), end="\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
