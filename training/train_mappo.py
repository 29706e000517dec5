"""Train JAX MAPPO or IPPO on an mjmarl preset (a thin wrapper over mjmarl.tools.runs).

    python training/train_mappo.py picking-2ag-easy --total-timesteps 300000
    python training/train_mappo.py coverage-4ag --algo ippo --num-seeds 3 --backend mjx
    python training/train_mappo.py picking-2ag-easy -h        # every option

The same as ``mjmarl train PRESET --algo mappo|ippo|cppo-cfb [options]``.
"""

from __future__ import annotations

import sys

from mjmarl.tools.runs import script_main

if __name__ == "__main__":
    sys.exit(script_main("mappo", sys.argv[1:], "train_mappo.py"))
