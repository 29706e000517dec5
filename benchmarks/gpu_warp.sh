#!/usr/bin/env bash
# Issue 35's GPU runs on the lent machine (after the .wpK parts of
# benchmarks/gpu_wheels.sh were copied by earlier calls; gpu_setup.sh installs):
#   bash benchmarks/gpu_warp.sh warp    determinism check, then the default presets
#                                       on backend warp (+ raw and native Warp)
#   bash benchmarks/gpu_warp.sh mjx     picking-4ag on mjx and warp in turns, VMAS (3
#                                       scenarios, 4 agents), the other presets on mjx;
#                                       TRAIN_S=N: then the training comparison in N s
#   bash benchmarks/gpu_warp.sh all     one call's worth: VMAS, picking-4ag and two presets on
#                                       warp and mjx, the largest scenes on warp, determinism
#   bash benchmarks/gpu_warp.sh mini    VMAS and picking-4ag on warp and mjx at B = 65,536
#   bash benchmarks/gpu_warp.sh train   MAPPO picking-4ag, warp then mjx, same settings;
#                                       MuJoCo Warp's event trace of two scenes
# Every stage stops starting work at ${BUDGET_S:-560} s of the call.  XLA grows its
# pool on demand (no preallocation) so that Warp's own buffers fit beside it.
set -u -o pipefail
T0=$SECONDS
source benchmarks/gpu_setup.sh
export XLA_PYTHON_CLIENT_PREALLOCATE=false
left() { echo $(( ${BUDGET_S:-560} - (SECONDS - T0) )); }
# (most wanted first: a stage that runs out of budget skips the tail)
PLAN=${PLAN:-"picking-4ag:4096,16384,65536 coverage-16ag-hazards:16384 delivery-small-4ag:16384 \
coverage-64ag:4096 delivery-medium-8ag:16384 picking-4ag-coop:16384 coverage-4ag:16384 \
delivery-tiny-2ag:16384"}
train() {  # LIMIT_S: MAPPO picking-4ag on warp, then on mjx, same settings
    for b in warp mjx; do
        timeout $(( $1 + 90 )) python3 training/train_mappo.py picking-4ag --algo mappo \
            --backend $b --num-envs ${TRAIN_ENVS:-4096} --num-steps 64 --total-timesteps 400000000 \
            --time-limit "$1" --eval-episodes 16 --no-video --no-rerun --no-progress \
            --out-dir "/tmp/train-$b" > "/tmp/train-$b.log" 2>&1
        echo "== $b rc=$? t=$((SECONDS - T0)) s"; grep -v "^Module" "/tmp/train-$b.log" | tail -4
        cp "/tmp/train-$b/summary.json" "$OUT/train-$b.json"
    done
}
case "$1" in
warp)
    timeout 150 python3 benchmarks/gpu_determinism.py --out "$OUT/det.json" --num-envs ${DET_B:-4096} \
        --steps 100 --cases picking-4ag:warp picking-4ag:warp:nondet picking-4ag:mjx 2>&1 \
        | tee "$OUT/det.log"
    timeout $(left) python3 benchmarks/gpu.py --out "$OUT/gpu-warp.json" --backends warp --native \
        --budget-s $(( $(left) - 70 )) --min-seconds 1 --plan $PLAN 2>&1 | tee "$OUT/gpu-warp.log"
    ;;
mjx)
    timeout $(left) python3 benchmarks/gpu.py --out "$OUT/gpu-pick.json" --backends mjx,warp \
        --budget-s $(( $(left) - 100 )) --min-seconds 1 --vmas ${VMAS_B:-16384,65536} \
        --plan ${PICK_PLAN:-picking-4ag:16384,65536} 2>&1 | tee "$OUT/gpu-pick.log"
    timeout $(left) python3 benchmarks/gpu.py --out "$OUT/gpu-mjx.json" --backends mjx \
        --budget-s $(( $(left) - ${TRAIN_S:-0} - 40 )) --min-seconds 1 \
        --plan ${PLAN#picking-4ag:4096,16384,65536 } 2>&1 | tee "$OUT/gpu-mjx.log"
    if [ "${TRAIN_S:-0}" -gt 0 ]; then train $(( TRAIN_S / 2 - 40 )); fi
    ;;
all)  # one call: the core of warp + mjx + VMAS, then what the budget leaves
    timeout 60 python3 benchmarks/gpu.py --out "$OUT/gpu-vmas.json" --vmas ${VMAS_B:-65536} \
        --min-seconds 1 2>&1 | tee -a "$OUT/all.log"
    timeout $(left) python3 benchmarks/gpu.py --out "$OUT/gpu-both.json" --backends warp,mjx \
        --native --budget-s $(( $(left) - 220 )) --min-seconds 1 \
        --plan ${BOTH_PLAN:-picking-4ag:16384,65536 coverage-16ag-hazards:16384 delivery-small-4ag:16384} \
        2>&1 | tee -a "$OUT/all.log"
    timeout $(( $(left) - 80 )) python3 benchmarks/gpu.py --out "$OUT/gpu-warp.json" \
        --backends warp --native --budget-s $(( $(left) - 150 )) --min-seconds 1 \
        --plan ${WARP_PLAN:-coverage-64ag:4096 delivery-medium-8ag:16384} 2>&1 | tee -a "$OUT/all.log"
    timeout $(( $(left) - 5 )) python3 benchmarks/gpu_determinism.py --out "$OUT/det.json" \
        --num-envs ${DET_B:-4096} --steps 100 --cases picking-4ag:warp picking-4ag:warp:nondet 2>&1 \
        | tee -a "$OUT/all.log"
    ;;
mini)  # the speed target alone: VMAS simple_spread, then picking-4ag on warp and mjx
    timeout 50 python3 benchmarks/gpu.py --out "$OUT/gpu-vmas.json" --vmas ${VMAS_B:-65536} \
        --min-seconds 1 2>&1 | tee -a "$OUT/all.log"
    timeout $(left) python3 benchmarks/gpu.py --out "$OUT/gpu-both.json" --backends warp,mjx \
        --native --budget-s $(( $(left) - 60 )) --min-seconds 1 \
        --plan ${BOTH_PLAN:-picking-4ag:65536} 2>&1 | tee -a "$OUT/all.log"
    ;;
train)
    train ${TRAIN_LIMIT:-75}
    timeout $(left) python3 benchmarks/gpu_warp_profile.py --out "$OUT/warp-profile.json" \
        --plan picking-4ag:16384 delivery-small-4ag:16384 --steps 10 2>&1 | tee "$OUT/prof.log"
    ;;
*) echo "usage: gpu_warp.sh warp|mjx|all|mini|train"; exit 2 ;;
esac
