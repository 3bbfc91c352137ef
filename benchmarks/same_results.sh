#!/usr/bin/env bash
# Six runs that cover the driver's paths (default retriever; re-ranking; partial
# divide-and-conquer; nocvl vpr with re-ranking; worker processes; an images-only scene that is
# reconstructed), into one output root. Run it before and after a change, then compare:
#   bash benchmarks/same_results.sh /tmp/before     # on the old commit
#   bash benchmarks/same_results.sh /tmp/after      # on the new one
#   python benchmarks/output_digest.py /tmp/before > before.json
#   python benchmarks/output_digest.py /tmp/after > after.json && diff before.json after.json
# The scene run needs ../shared/data/sacre_coeur beside the checkout; it is left out without it.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=$1
NOCVL=${NOCVL:-.venv/bin/nocvl}
rm -rf "$OUT" && mkdir -p "$OUT/logs"
common=(--features sift --matcher mnn --out "$OUT/outputs" --pairs-dir "$OUT/outputs/pairs")
$NOCVL run --dataset synthetic "${common[@]}" > "$OUT/logs/default.txt" 2>&1
$NOCVL run --dataset synthetic --retrieval vlad --rerank 5 "${common[@]}" > "$OUT/logs/rerank.txt" 2>&1
$NOCVL run --dataset synthetic_night --retrieval vlad --db-retrieval vlad-xfeat --db-retrieval-opt num_words=128 \
    "${common[@]}" > "$OUT/logs/pdc.txt" 2>&1
$NOCVL vpr --dataset synthetic_night --retrieval vlad --rerank 5 --out "$OUT/outputs" > "$OUT/logs/vpr.txt" 2>&1
$NOCVL run --dataset synthetic --retrieval vlad --executor processes --workers 2 --run-name procs \
    "${common[@]}" > "$OUT/logs/processes.txt" 2>&1
scene=../shared/data/sacre_coeur
if [ -d "$scene/mapping" ]; then
    $NOCVL run --dataset "colmap:$PWD/$scene" --retrieval vlad "${common[@]}" > "$OUT/logs/scene.txt" 2>&1
fi
echo "outputs in $OUT/outputs; logs in $OUT/logs"
