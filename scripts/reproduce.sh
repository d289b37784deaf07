#!/usr/bin/env bash
# Reproduce the paper's tables: trains every run below and writes docs/results.md.
#
# Writes docs/results.md and, beside it, docs/results.json (one record per run and part).
#
#   scripts/reproduce.sh [--data <root>] [--runs <dir>] [--out <file.md>] [--jobs N]
#                        [--only <group>/<variant>]
#
# `--only` takes a grep pattern of run names: `--only zara1/k20` remakes that one run,
# `--only '.*/k6-min'` that variant on every split (no report either way).
#
# <root> holds eth_ucy/ and vtp_tl/ (default: $RANKFORMER_DATA, else ../shared/data).
# Runs: per ETH/UCY split, the full model (scripts/eth_ucy.toml) at K=6 with seeds 0, 1, 2 and
# K=1 and K=6 without inter-agent paths, at K=20 with speed residuals, an output layer per
# mode, neighbour-token dropout, speed augmentation, an endpoint term and residual dropout
# (scripts/eth_ucy_k20.toml; on the eth split scripts/eth_ucy_k20_eth.toml, what that split's
# own data chose: see below), the best-of-6 model `k6-min` (the same recipe with the endpoint
# term at 1.0 and a ranker that reads the proposed paths, scripts/eth_ucy_k6min.toml; on the eth
# split scripts/eth_ucy_k6min_eth.toml, its own K=20 recipe with the endpoint term at 1.0; at
# K=6, chosen on validation minADE), the
# paper's model
# (scripts/paper.toml) at K=6, and the own-states
# MLP baseline (scripts/mlp.toml) at K=1, 6, 20; the merge-zone simulator with spatial
# attention on/off × K=1/K=5; one K=5 run on the vtp_tl drone sample. `--jobs` runs go at once,
# each on one thread (RAYON_NUM_THREADS=1; two single-threaded runs use 2 cores better than one
# run on two). Epochs per run are fixed (not minutes), so the same seed gives the same numbers
# on any machine; the budget is stated in docs/results.md. Each config file says what it
# changes from the defaults, and why. A finished run is kept; an interrupted one resumes
# exactly from its last checkpoint.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

data="${RANKFORMER_DATA:-$(pwd)/../shared/data}"
runs=runs/reproduce
out=docs/results.md
jobs=2
only=""
# Epochs per variant (ETH/UCY); the simulator and vtp_tl have their own below.
e_full=${E_FULL:-8}
# The eth split's K=20 run: twelve epochs, which its own rule kept (docs/results-tried.md,
# session 43: −0.85% over two seeds); the other splits' folds dropped them (seed 1 +2.3% / +4.1%).
e_k20_eth=${E_K20_ETH:-12}
e_paper=${E_PAPER:-4}
e_mlp=${E_MLP:-20}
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
        --only) only="$2"; shift 2 ;;
        *) echo "unknown option $1 (see the header of $0)" >&2; exit 2 ;;
    esac
done
[ -d "$data/eth_ucy" ] || { echo "error: no $data/eth_ucy (pass --data <root>; README says where to get ETH/UCY)" >&2; exit 2; }

cargo build --release -p rankformer-cli --quiet
bin=$(pwd)/target/release/rankformer
mkdir -p "$runs"
# The machine, for the report's training table (timings mean little without it).
simd=$(grep -o -w -E 'avx512f|avx2|fma' /proc/cpuinfo 2>/dev/null | sort -u | tr '\n' ' ' | sed 's/ $//')
echo "$(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1) (lscpu family \
$(lscpu 2>/dev/null | sed -n 's/^CPU family: *//p' | head -1), model \
$(lscpu 2>/dev/null | sed -n 's/^Model: *//p' | head -1); $(nproc) CPUs; ${simd:-no AVX2})" \
    > "$runs/machine.txt"
list="$runs/jobs.txt"
: > "$list"
for split in $splits; do
    d="--data $data --split $split"
    full="$d --config scripts/eth_ucy.toml --epochs $e_full"
    echo "$split/k1-nospatial $full --k 1 --no-spatial" >> "$list"
    echo "$split/k6-nospatial $full --k 6 --no-spatial" >> "$list"
    for seed in 0 1 2; do
        echo "$split/k6-seed$seed $full --k 6 --seed $seed" >> "$list"
    done
    k20="$d --config scripts/eth_ucy_k20.toml --epochs $e_full --k 20 --select min-ade"
    k6min="$d --config scripts/eth_ucy_k6min.toml --epochs $e_full --k 6 --select min-ade"
    if [ "$split" = eth ]; then
        # The eth split's own rule (docs/results-tried.md, session 26): the folds that chose
        # three of the K=20 recipe's changes validate on biwi_eth_val.txt, frames of this
        # split's test part. Judged on data of this split only, the three were not kept: its
        # K=20 runs use scripts/eth_ucy_k20_eth.toml. Its best-of-6 model is that recipe
        # with the endpoint term at 1.0 (that rule kept the term in session 27, and dropped
        # the three changes at K=6 too in session 41), without the ranker's paths (session 33).
        # The same rule kept twelve epochs for its K=20 run (session 43).
        k20="$d --config scripts/eth_ucy_k20_eth.toml --epochs $e_k20_eth --k 20 --select min-ade"
        k6min="$d --config scripts/eth_ucy_k6min_eth.toml --epochs $e_full --k 6 --select min-ade"
    fi
    echo "$split/k20 $k20" >> "$list"
    echo "$split/k6-min $k6min" >> "$list"
    echo "$split/paper-k6 $d --config scripts/paper.toml --epochs $e_paper --k 6" >> "$list"
    mlp="$d --config scripts/mlp.toml --epochs $e_mlp"
    echo "$split/mlp-k1 $mlp --k 1" >> "$list"
    echo "$split/mlp-k6 $mlp --k 6" >> "$list"
    echo "$split/mlp-k20 $mlp --k 20 --select min-ade" >> "$list"
done
sim="--dataset synthetic --sim-minutes 30 --config scripts/vehicles.toml --epochs $e_sim"
echo "sim/k1-nospatial $sim --k 1 --no-spatial" >> "$list"
echo "sim/k5-nospatial $sim --k 5 --no-spatial" >> "$list"
echo "sim/k1 $sim --k 1" >> "$list"
echo "sim/k5 $sim --k 5" >> "$list"
if [ -d "$data/vtp_tl/train" ]; then
    echo "vtp/k5 --dataset csv --data $data/vtp_tl --config scripts/vehicles.toml --k 5 --epochs $e_vtp" >> "$list"
fi
# `--only <pattern>`: the runs it names by themselves (same commands, same numbers), no report.
if [ -n "$only" ]; then
    grep -q "^$only " "$list" || { echo "error: no run $only in $list" >&2; exit 2; }
    grep "^$only " "$list" > "$list.only"
    mv "$list.only" "$list"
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
    # One tape a step (`--shards 1`): the numbers of every run so far. (Four shards would also
    # be faster on one thread, docs/benchmarks.md item 31, but every number would change.)
    if RAYON_NUM_THREADS=1 "$bin" train "$@" --shards 1 --out "$dir" --quiet \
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
[ -z "$only" ] || exit 0
"$bin" report --runs "$runs" --out "$out" --json "${out%.md}.json" --notes docs/results-tried.md --command "scripts/reproduce.sh${args:+ $args}"
echo "all: $(( (SECONDS - start) / 60 )) min → $out"
