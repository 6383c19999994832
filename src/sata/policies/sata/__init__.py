"""The SaTA policy family as a LeRobot policy plugin (``--policy.type=sata``)."""

from sata.policies.sata.configuration_sata import METHODS, SIZES, SataConfig, SataConfigError
from sata.policies.sata.modeling_sata import SataModel, SataPolicy
from sata.policies.sata.processor_sata import make_sata_pre_post_processors

__all__ = [
    "METHODS",
    "SIZES",
    "SataConfig",
    "SataConfigError",
    "SataModel",
    "SataPolicy",
    "make_sata_pre_post_processors",
]
