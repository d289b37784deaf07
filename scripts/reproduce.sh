#!/usr/bin/env bash
# Reproduce the paper's tables: trains every run below and writes docs/results.md.
#
#   scripts/reproduce.sh [--data <root>] [--runs <dir>] [--out <file.md>] [--jobs N]
#
# <root> holds eth_ucy/ and vtp_tl/ (default: $RANKFORMER_DATA, else ../shared/data).
# Runs: per ETH/UCY split, K=1 and K=6 without spatial attention, the full K=6 model with
# seeds 0, 1, 2, and the full model with K=20; the merge-zone simulator with spatial
# attention on/off × K=1/K=5; one K=5 run on the vtp_tl drone sample. `--jobs` runs go at
# once, each on one thread (RAYON_NUM_THREADS=1; two single-threaded runs use 2 cores better
# than one run on two). Epochs per run are fixed (not minutes), so the same seed gives the
# same numbers on any machine; the budget is stated in docs/results.md. Every run reads
# scripts/reproduce.toml (what it changes from the defaults, and why, is in that file). A finished run is
# kept; an interrupted one resumes exactly from its last checkpoint.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

data="${RANKFORMER_DATA:-$(pwd)/../shared/data}"
runs=runs/reproduce
out=docs/results.md
jobs=2
# Epochs per variant (ETH/UCY); the simulator and vtp_tl have their own below.
e_k1=${E_K1:-6}
e_k6=${E_K6:-4}
e_k20=${E_K20:-2}
e_sim=${E_SIM:-60}
e_vtp=${E_VTP:-2}
# The ETH/UCY splits to run (all five for the tables; fewer for a quick check).
splits=${SPLITS-eth hotel univ zara1 zara2}
args="$*"
while [ $# -gt 0 ]; do
    case "$1" in
        --data) data="$2"; shift 2 ;;
        --runs) runs="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        --jobs) jobs="$2"; shift 2 ;;
        *) echo "unknown option $1 (see the header of $0)" >&2; exit 2 ;;
    esac
done
[ -d "$data/eth_ucy" ] || { echo "error: no $data/eth_ucy (pass --data <root>; README says where to get ETH/UCY)" >&2; exit 2; }

cargo build --release -p rankformer-cli --quiet
bin=$(pwd)/target/release/rankformer
mkdir -p "$runs"
list="$runs/jobs.txt"
: > "$list"
for split in $splits; do
    d="--data $data --split $split"
    echo "$split/k1-nospatial $d --k 1 --no-spatial --epochs $e_k1" >> "$list"
    echo "$split/k6-nospatial $d --k 6 --no-spatial --epochs $e_k6" >> "$list"
    for seed in 0 1 2; do
        echo "$split/k6-seed$seed $d --k 6 --seed $seed --epochs $e_k6" >> "$list"
    done
    echo "$split/k20 $d --k 20 --epochs $e_k20" >> "$list"
done
sim="--dataset synthetic --sim-minutes 30"
echo "sim/k1-nospatial $sim --k 1 --no-spatial --epochs $e_sim" >> "$list"
echo "sim/k5-nospatial $sim --k 5 --no-spatial --epochs $e_sim" >> "$list"
echo "sim/k1 $sim --k 1 --epochs $e_sim" >> "$list"
echo "sim/k5 $sim --k 5 --epochs $e_sim" >> "$list"
if [ -d "$data/vtp_tl/train" ]; then
    echo "vtp/k5 --dataset csv --data $data/vtp_tl --k 5 --epochs $e_vtp" >> "$list"
fi

run_one() {
    local name=$1 bin=$2 runs=$3; shift 3
    local dir="$runs/$name"
    if [ -f "$dir/resources.json" ]; then
        echo "kept   $name"
        return 0
    fi
    local resume=()
    if [ -f "$dir/last.safetensors" ]; then
        resume=(--resume)
    else
        rm -rf "$dir"
    fi
    mkdir -p "$(dirname "$dir")"
    local start=$SECONDS
    if RAYON_NUM_THREADS=1 "$bin" train "$@" --config scripts/reproduce.toml --out "$dir" --quiet \
        "${resume[@]}" > "$dir.log" 2>&1; then
        echo "done   $name ($((SECONDS - start)) s)"
    else
        echo "FAILED $name (see $dir.log)" >&2
        return 1
    fi
}
export -f run_one

start=$SECONDS
echo "$(wc -l < "$list") runs, $jobs at a time, into $runs"
# shellcheck disable=SC2016
xargs -P "$jobs" -L 1 bash -c 'run_one "$0" "$1" "$2" "${@:3}"' < <(awk -v b="$bin" -v r="$runs" '{ $1 = $1 " " b " " r; print }' "$list")
echo "training: $(( (SECONDS - start) / 60 )) min"
"$bin" report --runs "$runs" --out "$out" --notes docs/results-tried.md --command "scripts/reproduce.sh${args:+ $args}"
echo "all: $(( (SECONDS - start) / 60 )) min → $out"
