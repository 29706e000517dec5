"""Train shared-parameter PPO (Stable-Baselines3) on an mjmarl preset.

    python training/train_sb3_ppo.py picking-2ag-easy
    python training/train_sb3_ppo.py picking-2ag-easy --total-timesteps 300000 --out-dir runs/easy
    python training/train_sb3_ppo.py coverage-4ag --set action_mode=discrete
    python training/train_sb3_ppo.py picking-2ag-easy -h        # every option

The same as ``mjmarl train PRESET --algo sb3-ppo [options]`` (a thin wrapper
over :func:`mjmarl.tools.runs.script_main`).
"""

from __future__ import annotations

import sys

from mjmarl.tools.runs import script_main

if __name__ == "__main__":
    sys.exit(script_main("sb3-ppo", sys.argv[1:], "train_sb3_ppo.py"))
