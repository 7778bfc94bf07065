"""NDP beside LeRobot's own policies (ACT, Diffusion): lerobot-train + lerobot-eval, resumable.

The study, its decisions and its budgets: :mod:`ndp_il.studies.lerobot_policies` (``--help``
for the options).

    python tools/lerobot_policies.py [--out outputs/lerobot_policies] [--tasks throw,pick] \
        [--policies ndp,act,diffusion] [--steps act=400,pick:diffusion=300] [--dry-run]
"""

from ndp_il.studies.lerobot_policies import main

if __name__ == "__main__":
    raise SystemExit(main())
