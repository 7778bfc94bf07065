"""ndp-il inside LeRobot: NDP as a ``--policy.type=ndp`` plugin, the tasks as ``--env.type=ndp_il``.

lerobot 0.4.4 finds a plugin policy by naming convention: the config class ``NDPConfig`` in
``<package>.configuration_ndp``, the policy ``NDPPolicy`` in ``<package>.modeling_ndp`` and
``make_ndp_pre_post_processors`` in ``<package>.processor_ndp``; this package holds the three
and the environment config. The distribution ``lerobot_policy_ndp``
(``ndp_il/lerobot/distribution``) makes lerobot import them (:func:`register`).
"""


def register() -> None:
    """Register the policy and environment types with lerobot (idempotent: imports only)."""
    import ndp_il.lerobot.configuration_ndp  # noqa: F401
    import ndp_il.lerobot.env  # noqa: F401
