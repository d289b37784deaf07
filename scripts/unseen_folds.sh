#!/usr/bin/env bash
# Judge a training recipe on a site it never saw, from training data only: the nested
# eth-held-out folds of scripts/cross_scene_folds.sh --unseen-test (`hotel.eth`, `univ.eth`,
# `zara1.eth`, `zara2.eth`: each trains on its split's other sites, picks its epoch on their
# validation files and is scored once on every file of the eth site), for one or more seeds.
# This is how docs/results-tried.md's fold figures are made (sessions 29–36).
#
#   scripts/unseen_folds.sh <data-root> <runs-dir> <config> <tag> <seed>...
#
# e.g. scripts/unseen_folds.sh ../shared/data runs/folds scripts/eth_ucy_k20.toml base 0 1
#
# Each run is `rankformer train --data <runs-dir>/folds --split <fold> --config <config>
# --epochs $EPOCHS --k $K --select min-ade --shards 1 --seed <seed>` into
# `<runs-dir>/<tag>-s<seed>-<fold>`, one thread each, $JOBS at a time (one tape a step and
# one thread: the numbers of docs/results.md's runs). A run stopped part-way continues with
# `--resume` when the script is started again; a scored run is kept. Then
# `rankformer eval --run <run> --data <runs-dir>/folds --split <fold> --format json` (the
# test part: the held-out site) into `<run>/unseen.json`, and one line a run and a mean a
# seed on stdout: minADE_K / minFDE_K on the unseen site.
#
# Environment: EPOCHS (8), K (20), JOBS (2), FOLDS ("hotel.eth univ.eth zara1.eth
# zara2.eth"), RANKFORMER (the binary; default target/release/rankformer, built if absent).
#
# These folds validate on frames of the eth split's test part (cross_scene_folds.sh says why):
# a recipe chosen on them is clean for the other four splits, not for eth.
set -euo pipefail
[ $# -ge 5 ] || {
    echo "usage: $0 <data-root> <runs-dir> <config> <tag> <seed>..." >&2
    exit 2
}
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
data=$1 runs=$2 config=$3 tag=$4
shift 4
seeds=("$@")
epochs=${EPOCHS:-8}
k=${K:-20}
jobs=${JOBS:-2}
folds=${FOLDS:-hotel.eth univ.eth zara1.eth zara2.eth}
[ -f "$config" ] || { echo "error: no config $config" >&2; exit 2; }
for s in "${seeds[@]}"; do
    [[ "$s" =~ ^[0-9]+$ ]] || { echo "error: seed '$s' is not a non-negative integer" >&2; exit 2; }
done
bin=${RANKFORMER:-$here/../target/release/rankformer}
if [ ! -x "$bin" ]; then
    (cd "$here/.." && cargo build --release -p rankformer-cli --quiet)
fi
bin=$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")
config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")
mkdir -p "$runs"
runs=$(cd "$runs" && pwd)
[ -d "$runs/folds/eth_ucy" ] || "$here/cross_scene_folds.sh" --unseen-test "$data" "$runs/folds" >/dev/null

list=$(mktemp)
trap 'rm -f "$list"' EXIT
for s in "${seeds[@]}"; do
    for f in $folds; do
        echo "$s $f" >>"$list"
    done
done

fold_run() { # <seed> <fold>; the rest from the environment
    local seed=$1 fold=$2
    local dir="$UF_RUNS/$UF_TAG-s$seed-$fold"
    [ -s "$dir/unseen.json" ] && return 0
    local resume=()
    if [ -f "$dir/last.safetensors" ]; then
        resume=(--resume)
    else
        rm -rf "$dir"
    fi
    local start=$SECONDS
    if ! RAYON_NUM_THREADS=1 "$UF_BIN" train --data "$UF_RUNS/folds" --split "$fold" \
        --config "$UF_CONFIG" --epochs "$UF_EPOCHS" --k "$UF_K" --select min-ade --shards 1 \
        --seed "$seed" --out "$dir" --quiet "${resume[@]}" >"$dir.log" 2>&1; then
        echo "FAILED $dir (see $dir.log)" >&2
        return 1
    fi
    RAYON_NUM_THREADS=1 "$UF_BIN" eval --run "$dir" --data "$UF_RUNS/folds" --split "$fold" \
        --format json >"$dir/unseen.json.part"
    mv "$dir/unseen.json.part" "$dir/unseen.json"
    echo "done $UF_TAG-s$seed-$fold ($((SECONDS - start)) s)" >&2
}
export -f fold_run
export UF_RUNS=$runs UF_TAG=$tag UF_BIN=$bin UF_CONFIG=$config UF_EPOCHS=$epochs UF_K=$k
# shellcheck disable=SC2016
xargs -P "$jobs" -L 1 bash -c 'fold_run "$0" "$1"' <"$list"

# One line a run, then each seed's mean over the folds (the metric names of eval's JSON).
field() { # <json> <name>: the model's figure, the first "name": (the baselines follow it)
    grep -o "\"$2\": *[-0-9.eE+]*" "$1" | head -1 | sed 's/.*: *//'
}
printf 'run\tmin_ade\tmin_fde\n'
for s in "${seeds[@]}"; do
    sum_ade=0 sum_fde=0 n=0
    for f in $folds; do
        j="$runs/$tag-s$s-$f/unseen.json"
        a=$(field "$j" min_ade) d=$(field "$j" min_fde)
        printf '%s\t%.4f\t%.4f\n' "$tag-s$s-$f" "$a" "$d"
        sum_ade=$(echo "$sum_ade + $a" | bc -l) sum_fde=$(echo "$sum_fde + $d" | bc -l)
        n=$((n + 1))
    done
    printf '%s\t%.4f\t%.4f\n' "$tag-s$s-mean" "$(echo "$sum_ade / $n" | bc -l)" \
        "$(echo "$sum_fde / $n" | bc -l)"
done
