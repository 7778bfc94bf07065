"""lerobot_policy_ndp: what lerobot imports to find ndp-il's policy and environment types.

Importing it registers ``--policy.type=ndp`` (:mod:`ndp_il.lerobot.configuration_ndp`) and
``--env.type=ndp_il`` (:mod:`ndp_il.lerobot.env`) with lerobot's config registries.
"""

from ndp_il.lerobot import register

register()
