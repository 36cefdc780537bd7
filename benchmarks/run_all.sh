#!/usr/bin/env bash
# Runs every benchmark whose numbers BENCHMARKS.md quotes, one after another (about 45 minutes on
# 2 cores). Results land in benchmarks/results/<name>/; references are cached in $PSSFARM_DATA_DIR.
# Run it on a quiet machine: the quality runs are equal-time comparisons.
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH=${DRJIT_LIBLLVM_PATH:-/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1}
P=.venv/bin/pssfarm
R=benchmarks/results
SH=../shared/scenes
BEST='guided_best:{"guided_bounces":1,"combine":"all","split_threshold":512}'
ALL='guided_all:{"combine":"all"}'
# The farm's default (GuidingSpec preset "farm"): first bounce only, every sample in the image,
# adaptive guiding (a region keeps its tree only where it measured a gain).
FARM='farm:{"guided_bounces":1,"combine":"all","adaptive":true}'

$P bench throughput --scene $SH/veach-ajar/scene.xml --res 320x180 --spp 64 --repeats 3 --out $R/throughput-veach-ajar
$P bench quality --scene $SH/veach-ajar/scene.xml --res 320x180 --seconds 20 --ref-spp 4096 --variant "$ALL" --variant "$BEST" --variant "$FARM" --out $R/quality-veach-ajar
$P bench quality --scene scenes/door-gap/scene.xml --res 320x180 --seconds 15 --ref-spp 4096 --variant "$BEST" --variant "$FARM" --out $R/quality-door-gap
$P bench quality --scene scenes/direct/scene.xml --res 128x128 --seconds 10 --ref-spp 4096 --variant "$BEST" --variant "$FARM" --out $R/quality-direct
$P bench quality --scene $SH/cornell-box/scene.xml --res 128x128 --seconds 10 --ref-spp 4096 --variant "$BEST" --variant "$FARM" --out $R/quality-cornell-box
$P bench quality --scene $SH/staircase2/scene.xml --res 320x180 --seconds 15 --ref-spp 4096 --variant "$BEST" --variant "$FARM" --out $R/quality-staircase2
$P bench quality --scene $SH/veach-bidir/scene.xml --res 128x128 --seconds 10 --ref-spp 4096 --variant "$BEST" --variant "$FARM" --out $R/quality-veach-bidir
.venv/bin/python benchmarks/experiments/guiding_gain.py --spp 512 --out $R/guiding-gain
$P bench zero-radiance --scene $SH/veach-ajar/scene.xml --res 160x90 --out $R/zero-radiance-veach-ajar
