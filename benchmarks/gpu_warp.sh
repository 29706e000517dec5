#!/usr/bin/env bash
# Issue 35's GPU runs on the lent machine (after the .wpK parts of
# benchmarks/gpu_wheels.sh were copied by earlier calls; gpu_setup.sh installs):
#   bash benchmarks/gpu_warp.sh warp    determinism check, then every default preset
#                                       on backend warp (+ raw and native Warp)
#   bash benchmarks/gpu_warp.sh mjx     picking-4ag on mjx and warp in turns, VMAS (3
#                                       scenarios, 4 agents), the other presets on mjx
#   bash benchmarks/gpu_warp.sh train   MAPPO picking-4ag, warp then mjx, same settings;
#                                       MuJoCo Warp's event trace of two scenes
# Every stage stops starting work at ${BUDGET_S:-560} s of the call.  XLA grows its
# pool on demand (no preallocation) so that Warp's own buffers fit beside it.
set -u -o pipefail
T0=$SECONDS
source benchmarks/gpu_setup.sh
export XLA_PYTHON_CLIENT_PREALLOCATE=false
left() { echo $(( ${BUDGET_S:-560} - (SECONDS - T0) )); }
PLAN=${PLAN:-"picking-4ag:4096,16384,65536 picking-4ag-coop:16384 coverage-4ag:16384 \
coverage-16ag-hazards:16384 coverage-64ag:4096 delivery-tiny-2ag:16384 \
delivery-small-4ag:16384 delivery-medium-8ag:16384"}
case "$1" in
warp)
    timeout 150 python3 benchmarks/gpu_determinism.py --out "$OUT/det.json" --num-envs 4096 \
        --steps 100 --cases picking-4ag:warp picking-4ag:warp:nondet picking-4ag:mjx 2>&1 \
        | tee "$OUT/det.log"
    timeout $(left) python3 benchmarks/gpu.py --out "$OUT/gpu-warp.json" --backends warp --native \
        --budget-s $(( $(left) - 70 )) --min-seconds 1 --plan $PLAN 2>&1 | tee "$OUT/gpu-warp.log"
    ;;
mjx)
    timeout $(left) python3 benchmarks/gpu.py --out "$OUT/gpu-pick.json" --backends mjx,warp \
        --budget-s $(( $(left) - 100 )) --min-seconds 1 --vmas 16384,65536 \
        --plan picking-4ag:4096,16384,65536 2>&1 | tee "$OUT/gpu-pick.log"
    timeout $(left) python3 benchmarks/gpu.py --out "$OUT/gpu-mjx.json" --backends mjx \
        --budget-s $(( $(left) - 40 )) --min-seconds 1 --plan ${PLAN#picking-4ag:4096,16384,65536 } \
        2>&1 | tee "$OUT/gpu-mjx.log"
    ;;
train)
    for b in warp mjx; do
        timeout 200 python3 training/train_mappo.py picking-4ag --algo mappo --backend $b \
            --num-envs 4096 --num-steps 64 --total-timesteps 400000000 --time-limit 75 \
            --eval-episodes 16 --no-video --no-rerun --no-progress --out-dir "/tmp/train-$b" \
            > "$OUT/train-$b.log" 2>&1
        echo "== $b rc=$? t=$((SECONDS - T0)) s"; tail -3 "$OUT/train-$b.log"
        cp "/tmp/train-$b/summary.json" "$OUT/train-$b.json"
    done
    timeout $(left) python3 benchmarks/gpu_warp_profile.py --out "$OUT/warp-profile.json" \
        --plan picking-4ag:16384 delivery-small-4ag:16384 --steps 10 2>&1 | tee "$OUT/prof.log"
    ;;
*) echo "usage: gpu_warp.sh warp|mjx|train"; exit 2 ;;
esac
