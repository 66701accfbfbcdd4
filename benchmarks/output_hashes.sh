#!/usr/bin/env bash
# Hashes of what the code under test writes, to compare two commits byte for byte.
#
#     bash benchmarks/output_hashes.sh OUTDIR > a.sha256      # with one commit's venv active
#     bash benchmarks/output_hashes.sh OUTDIR > b.sha256      # with the other's
#     diff a.sha256 b.sha256                                  # empty: the same bytes
#
# Records the default scenario in-process (700 frames), replays every policy on it for 250
# frames with --out (MCAP bytes) and --summary-json, replays MC one run at a time, and
# simulates the manoeuvre profile (every policy, 2 trials), the paper profile's seed 26
# (every policy) and the loop profile (h-etp, c-etc). About 1 minute on an idle 2-core
# machine. OUTDIR is emptied first. A speed-up that claims to change no output must leave
# the diff empty (this is how the speed work after commit b74f013 was checked).
set -euo pipefail
out=${1:?usage: output_hashes.sh OUTDIR}
rm -rf "$out"
mkdir -p "$out"
cd "$out"
crn-hil record --inproc --out p.mcap --quiet >/dev/null
crn-hil replay p.mcap --policy all --frames 250 --out r.mcap --summary-json r.json --quiet >/dev/null
crn-hil replay p.mcap --policy mc --seed 5 --frames 120 --out mc.mcap --batch 1 --quiet >/dev/null
crn-hil simulate --scenario manoeuvre --policy all --trials 2 --seed 3 --frames 200 --summary-json m.json --quiet >/dev/null
crn-hil simulate --scenario paper --policy all --seed 26 --frames 300 --summary-json s26.json --quiet >/dev/null
crn-hil simulate --scenario loop --policy h-etp --policy c-etc --frames 400 --summary-json loop.json --quiet >/dev/null
sha256sum ./*.mcap ./*.json | sort -k2
