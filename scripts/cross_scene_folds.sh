#!/usr/bin/env bash
# Leave-one-scene-out folds inside each ETH/UCY split's training scenes: a validation of
# generalisation to an unseen scene made from training data only.
#
#   scripts/cross_scene_folds.sh [--unseen-test] <data-root> <out-root>
#
# The Social-GAN split's validation part holds later frames of the training scenes, so it
# rewards what a model learns about those scenes; the test part is a scene never seen. A fold
# `<split>.<group>` trains on the split's training files of every scene group but <group>
# and validates on <group>'s validation files (its `test/` repeats them, since `train` reports
# a test part; never read it as a test figure). Groups are recording sites: eth (biwi_eth),
# hotel (biwi_hotel), zara (crowds_zara*), univ (students*, uni_examples). No file of a
# split's test part is read: every fold of split <s> is made from <s>'s train/ and val/ only.
# The folds are symbolic links to the original files (nothing is copied).
#
# With --unseen-test each fold is the leave-one-out protocol itself, one level down: `train/`
# as above, `val/` the validation files of the scene groups it trains on (what `train` picks
# its epoch on, as the real protocol does), and `test/` every file of the held-out group,
# training and validation files both (about twice the windows of its validation files alone).
# Read the unseen-scene figure with `rankformer eval --run <run> --data <out-root> --split
# <fold>` (the test part). Without the option the epoch is picked on the very windows that
# report it (docs/results-tried.md, session 29).
#
# A choice made on the folds of split <s> is clean for <s> only. Each scene's `_val` file is
# the last frames of the recording that is another split's test file: `biwi_eth_val.txt`
# (what the folds `<s>.eth` validate on) holds the last frames of `biwi_eth.txt`, the eth
# split's test part. So a recipe chosen on the folds `hotel.eth`, `univ.eth`, `zara1.eth`
# and `zara2.eth` is chosen on frames of the eth split's test part when it is applied to
# the eth split; for that split, judge it on its own folds `eth.hotel`, `eth.univ` and
# `eth.zara` (docs/results-tried.md, session 26).
set -euo pipefail
nested=0
if [ "${1:-}" = "--unseen-test" ]; then
    nested=1
    shift
fi
[ $# -eq 2 ] || { echo "usage: $0 [--unseen-test] <data-root> <out-root>" >&2; exit 2; }
root=$(cd "$1" && pwd)/eth_ucy
out=$2
[ -d "$root" ] || { echo "error: no $root (README says where to get ETH/UCY)" >&2; exit 2; }
group_of() {
    case "$1" in
        biwi_eth*) echo eth ;;
        biwi_hotel*) echo hotel ;;
        crowds_zara*) echo zara ;;
        students* | uni_examples*) echo univ ;;
        *) echo "error: no scene group for $1" >&2; exit 2 ;;
    esac
}
for split in eth hotel univ zara1 zara2; do
    [ -d "$root/$split/train" ] || { echo "error: no $root/$split/train" >&2; exit 2; }
    groups=$(for f in "$root/$split/train"/*.txt; do group_of "$(basename "$f")"; done | sort -u)
    for held in $groups; do
        fold="$out/eth_ucy/$split.$held"
        rm -rf "$fold"
        mkdir -p "$fold/train" "$fold/val" "$fold/test"
        for f in "$root/$split/train"/*.txt; do
            [ "$(group_of "$(basename "$f")")" = "$held" ] || ln -s "$f" "$fold/train/"
        done
        for f in "$root/$split/val"/*.txt; do
            if [ "$(group_of "$(basename "$f")")" = "$held" ]; then
                [ "$nested" -eq 1 ] || ln -s "$f" "$fold/val/"
                ln -s "$f" "$fold/test/"
            elif [ "$nested" -eq 1 ]; then
                ln -s "$f" "$fold/val/"
            fi
        done
        if [ "$nested" -eq 1 ]; then
            for f in "$root/$split/train"/*.txt; do
                [ "$(group_of "$(basename "$f")")" != "$held" ] || ln -s "$f" "$fold/test/"
            done
        fi
        echo "$split.$held: $(ls "$fold/train" | wc -l) training files, $(ls "$fold/val" | wc -l) validation, $(ls "$fold/test" | wc -l) held-out"
    done
done
