"""LeRobot plugin entry point for SaTA.

LeRobot imports every installed distribution whose name starts with ``lerobot_policy_``, by that
name, before it parses ``--policy.type`` (``lerobot.utils.import_utils.register_third_party_plugins``).
SaTA's distribution is called ``lerobot_policy_sata`` for that reason, and this module is what LeRobot
imports: it pulls in the ``sata`` package, whose policy configs register themselves with LeRobot when
the policy package is present.
"""

import sata  # noqa: F401
