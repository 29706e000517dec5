"""Train shared-parameter PPO (Stable-Baselines3) on an mjmarl preset.

    python training/train_sb3_ppo.py picking-2ag-easy
    python training/train_sb3_ppo.py picking-2ag-easy --total-timesteps 300000 --out-dir runs/easy
    python training/train_sb3_ppo.py coverage-4ag --set action_mode=discrete
    python training/train_sb3_ppo.py picking-2ag-easy -h        # every option

The same as ``mjmarl train PRESET --algo sb3-ppo [options]``: a thin wrapper
over :func:`mjmarl.algos.sb3_ppo.main` (see that module for the outputs).
"""

from __future__ import annotations

import sys

from mjmarl.algos.sb3_ppo import main

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1].startswith("-"):
        print("usage: train_sb3_ppo.py PRESET [options]   (PRESET -h lists the options)")
        sys.exit(0 if sys.argv[1:2] in (["-h"], ["--help"]) else 2)
    sys.exit(main(sys.argv[1], sys.argv[2:]))
