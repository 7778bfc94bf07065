"""NDP beside LeRobot's own policies (ACT, Diffusion): lerobot-train + lerobot-eval, resumable.

The study, its setups, budgets, seeds and decisions: :mod:`ndp_il.studies.lerobot_policies`
(``--help`` for the options).

    python tools/lerobot_policies.py [--out outputs/lerobot_policies] \
        [--setups throw,pick,push] [--policies ndp,act,diffusion] [--seeds 0 1 2] \
        [--epochs 71] [--steps act=400,pick-camera:diffusion=300] [--dry-run | --report-only]
"""

from ndp_il.studies.lerobot_policies import main

if __name__ == "__main__":
    raise SystemExit(main())
