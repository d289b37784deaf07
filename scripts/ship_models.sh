#!/usr/bin/env bash
# Ship the reproduction's models: from a finished `scripts/reproduce.sh`, writes
# models/<name>.safetensors, models/figures.csv, models/SHA256SUMS and models/README.md.
#
#   scripts/ship_models.sh [--runs <dir>] [--data <root>]
#
# <dir>: the reproduction's runs (default runs/reproduce); <root> holds eth_ucy/ (default:
# $RANKFORMER_DATA, else ../shared/data).
# Per ETH/UCY split the model `<split>` is the full K=6 run (scripts/eth_ucy.toml) whose
# selected epoch has the lowest validation top-1 ADE of the three seeds (chosen on validation,
# never on the test part), and `<split>-k20` the split's K=20 run (scripts/eth_ucy_k20.toml,
# its epoch selected on validation minADE₂₀: the best-of-20 model), `<split>-k6-min` the
# split's best-of-6 run (the same config at K=6, its epoch selected on validation minADE₆;
# the eth split's two runs follow its own rule, scripts/reproduce.sh);
# `sim` is the merge-zone simulator's full K=5 run. Each is exported in half precision
# (`rankformer export`) and evaluated again from the shipped file on its test and
# validation parts; the exact f32 checkpoint's test figures stand beside them, so that what
# half precision changes is stated.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

data="${RANKFORMER_DATA:-$(pwd)/../shared/data}"
runs=runs/reproduce
while [ $# -gt 0 ]; do
    case "$1" in
        --data) data="$2"; shift 2 ;;
        --runs) runs="$2"; shift 2 ;;
        *) echo "unknown option $1 (see the header of $0)" >&2; exit 2 ;;
    esac
done
[ -d "$data/eth_ucy" ] || { echo "error: no $data/eth_ucy (pass --data <root>)" >&2; exit 2; }
[ -f "$runs/sim/k5/resources.json" ] || { echo "error: $runs holds no finished reproduction (run scripts/reproduce.sh)" >&2; exit 2; }

cargo build --release -p rankformer-cli --quiet
bin=$(pwd)/target/release/rankformer
export RANKFORMER_DATA="$data"
export RAYON_NUM_THREADS=1
commit=$(git rev-parse --short HEAD)
mkdir -p models
figures=models/figures.csv
tmp=$(mktemp)
header=""

# The validation top-1 ADE of a run's selected epoch (the lowest of its metrics.csv rows).
val_top1() { awk -F, 'NR > 1 && (best == "" || $8 < best) { best = $8 } END { print best }' "$1/metrics.csv"; }

# eval's CSV row of the model (its first row) as `name,part,source,<eval columns>`.
rows() {
    local name=$1 source=$2; shift 2
    local part
    for part in test val; do
        local out
        out=$("$bin" eval "$@" --part "$part" --format csv)
        header=$(echo "$out" | head -1)
        echo "$name,$part,$source,$(echo "$out" | sed -n 2p)" >> "$tmp"
    done
}

declare -A chosen
for split in eth hotel univ zara1 zara2; do
    best="" seed=""
    for s in 0 1 2; do
        v=$(val_top1 "$runs/$split/k6-seed$s")
        if [ -z "$best" ] || awk -v a="$v" -v b="$best" 'BEGIN { exit !(a < b) }'; then
            best=$v seed=$s
        fi
    done
    chosen[$split]="$split/k6-seed$seed"
    chosen[$split-k20]="$split/k20"
    chosen[$split-k6-min]="$split/k6-min"
done
chosen[sim]="sim/k5"
names="eth hotel univ zara1 zara2 eth-k20 hotel-k20 univ-k20 zara1-k20 zara2-k20"
names="$names eth-k6-min hotel-k6-min univ-k6-min zara1-k6-min zara2-k6-min sim"

for name in $names; do
    run="$runs/${chosen[$name]}"
    "$bin" export --run "$run" --out "models/$name.safetensors" \
        --note "scripts/reproduce.sh run ${chosen[$name]} at $commit, exported by scripts/ship_models.sh"
    rows "$name" shipped --model "models/$name.safetensors"
    out=$("$bin" eval --run "$run" --format csv)
    echo "$name,test,f32,$(echo "$out" | sed -n 2p)" >> "$tmp"
done
{ echo "name,part,weights,$header"; cat "$tmp"; } > "$figures"
rm -f "$tmp"
(cd models && sha256sum ./*.safetensors | sed 's| \./| |' > SHA256SUMS)

# models/README.md from the figures.
field() { awk -F, -v n="$1" -v p="$2" -v w="$3" -v c="$4" '
    NR == 1 { for (i = 1; i <= NF; i++) col[$i] = i; next }
    $1 == n && $2 == p && $3 == w { print $(col[c]) }' "$figures"; }
size() { awk -v b="$(stat -c %s "models/$1.safetensors")" 'BEGIN { printf "%.2f MB", b / 1e6 }'; }
{
    cat <<EOF
# Shipped models

Exported by \`scripts/ship_models.sh\` (at commit \`$commit\`) from the runs of
\`scripts/reproduce.sh\` that \`docs/results.md\` reports; do not edit by hand. Use one by
name wherever a checkpoint is taken:

\`\`\`bash
rankformer eval --model zara1                        # zara1's test part from \$RANKFORMER_DATA
rankformer eval --model zara1-k20                    # the same with the best-of-20 model
rankformer eval --model zara1-k6-min                 # the same with the best-of-6 model
rankformer predict --model zara1 --dataset csv --data my_tracks --out predictions.csv  # my_tracks/test/*: frame agent x y, tab-separated
rankformer predict --model zara1 --stream < tracker_rows.csv
rankformer eval --model sim                          # the built-in simulator: no data needed
\`\`\`

and from Rust: \`Predictor::load(&rankformer::shipped::resolve("zara1")?)\`. The folder is
found through \`\$RANKFORMER_MODELS\`, else this one (where the binary was built).

| name | trained on (leave-one-out: tested on the scene left out) | run of the reproduction | file | weights |
|---|---|---|---|---|
EOF
    for name in $names; do
        case $name in
            sim) what="the built-in merge-zone simulator (vehicles, 30 simulated minutes; \`scripts/vehicles.toml\`, K=5, 60 epochs)" ;;
            eth-k20) what="ETH/UCY without eth (\`scripts/eth_ucy_k20_eth.toml\`, K=20, 12 epochs)" ;;
            *-k20) what="ETH/UCY without ${name%-k20} (\`scripts/eth_ucy_k20.toml\`, K=20, 8 epochs)" ;;
            eth-k6-min) what="ETH/UCY without eth (\`scripts/eth_ucy_k6min_eth.toml\`, K=6, 8 epochs: the K=20 recipe with the endpoint term at 1.0)" ;;
            *-k6-min) what="ETH/UCY without ${name%-k6-min} (\`scripts/eth_ucy_k6min.toml\`, K=6, 8 epochs: the K=20 recipe with the endpoint term at 1.0 and a ranker that reads the proposed paths)" ;;
            *) what="ETH/UCY without $name (\`scripts/eth_ucy.toml\`, K=6, 8 epochs)" ;;
        esac
        echo "| \`$name\` | $what | \`${chosen[$name]}\` | \`$name.safetensors\` | $(size $name), f16 |"
    done
    cat <<EOF

Each ETH/UCY model \`<split>\` is the full K=6 run of its split whose selected epoch has the
lowest validation top-1 ADE of the reproduction's three seeds (the validation part: held-out
frames of the training scenes; the test part is never used to choose); \`<split>-k20\` is the
split's one K=20 run, its epoch selected on validation minADE₂₀: the best-of-20 model, the
figure ETH/UCY papers usually report; \`<split>-k6-min\` is the same recipe at K=6 with the
endpoint term weighted 1.0 instead of 0.5, its epoch selected on validation minADE₆: the
best-of-6 model (for one prediction, \`<split>\` is the better model). \`eth-k20\` is what the
eth split's own data chose (\`docs/results-tried.md\`, sessions 26 and 43): it leaves out three
of the recipe's changes and trains twelve epochs. Protocol: \`sgan\`
(Social-GAN's leave-one-out windows: 8 observed + 12 predicted frames at 0.4 s, targets in all
20 frames, windows with ≥ 2 targets), metres, per-agent minimum; the simulator's test part is
its own seed + 2 (\`docs/results.md\`). The weights are stored in half precision (IEEE f16,
rounded to nearest): half the bytes of the f32 checkpoint; the last two columns say what
that changes on the test part.

| name | part | top-1 ADE/FDE | min-over-K ADE/FDE | share of targets whose most probable mode is the best | f32 checkpoint, test: top-1 | f32: min-over-K |
|---|---|---|---|---|---|---|
EOF
    for name in $names; do
        for part in test val; do
            f32a="" f32m=""
            if [ $part = test ]; then
                f32a="$(field $name test f32 top1_ade)/$(field $name test f32 top1_fde)"
                f32m="$(field $name test f32 min_ade)/$(field $name test f32 min_fde)"
            fi
            echo "| \`$name\` | $part | $(field $name $part shipped top1_ade)/$(field $name $part shipped top1_fde) | $(field $name $part shipped min_ade)/$(field $name $part shipped min_fde) | $(field $name $part shipped top1_hit_rate) | $f32a | $f32m |"
        done
    done
    cat <<EOF

Every figure above is in \`figures.csv\` (\`rankformer eval --format csv\` rows, one per
model, part and weights); a test evaluates \`sim\` (always) and \`hotel\` (when
\`RANKFORMER_DATA\` is set) from these files and checks them against it. \`SHA256SUMS\` holds
each file's digest (\`sha256sum -c SHA256SUMS\`); a test checks it too.
EOF
} > models/README.md
echo "models/: $(ls models/*.safetensors | wc -l) models, $(du -ch models/*.safetensors | tail -1 | cut -f1) in all"
