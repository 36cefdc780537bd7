#!/usr/bin/env bash
# The relay with world_auto (the relay preset since commit f41281b) against path and the farm
# preset on the shared scenes where its learning pass drops the world guide (their unguided
# samples mostly find light): 15 s per method, 3 seeds. About 35 minutes on 2 cores with the
# references (cached in $PSSFARM_DATA_DIR afterwards). Results in $OUT/<scene>/.
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH=${DRJIT_LIBLLVM_PATH:-/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1}
P=.venv/bin/pssfarm
OUT=${OUT:-/tmp/auto-bench}
SH=../shared/scenes
for s in "cornell-box 128x128 2048" "mitsuba-cbox 128x128 2048" "mitsuba-matpreview 171x128 2048" \
         "veach-mis 160x90 2048" "staircase2 320x180 4096"; do
    set -- $s
    $P bench quality --scene $SH/$1/scene.xml --seconds 15 --res $2 --ref-spp $3 --methods path,farm,relay \
        --seeds 3 --out $OUT/$1
done
