"""LeRobot plugin entry point for SaTA.

LeRobot imports every installed distribution whose name starts with ``lerobot_policy_``, by that
name, before it parses ``--policy.type`` (``lerobot.utils.import_utils.register_third_party_plugins``).
SaTA's distribution is called ``lerobot_policy_sata`` for that reason, and this module is what LeRobot
imports: importing ``sata.policies.sata`` registers ``SataConfig`` as ``--policy.type=sata``; LeRobot then
finds ``SataPolicy`` in ``modeling_sata`` and ``make_sata_pre_post_processors`` in ``processor_sata`` by its
naming convention.

It also installs SaTA's training data path (``sata.data.cache``): the dataset ``lerobot-train`` makes decodes
its images once into shared memory instead of once per sample, and reads action chunks without decoding
images; the samples are LeRobot's own, bit for bit. ``SATA_FRAME_CACHE=0`` in the environment switches it off.
Inside ``lerobot-train`` it makes the checkpoints atomic and self-checking (``sata.utils.checkpoints``), and
refuses ``--resume=true`` from a damaged checkpoint in one line.
"""

import sys as _sys

from sata.data import cache as _cache
from sata.policies.sata import SataConfig, SataPolicy, make_sata_pre_post_processors

_cache.install_lerobot_hook()
if "lerobot.scripts.lerobot_train" in _sys.modules:  # only where LeRobot's training loop runs
    from sata.experiments.train_entry import check_resume_checkpoint as _check_resume
    from sata.utils.checkpoints import install_lerobot_hooks as _install_checkpoint_hooks

    _install_checkpoint_hooks()
    if _error := _check_resume(_sys.argv[1:]):  # --resume=true from a damaged checkpoint: one line, not a traceback
        print(f"error: {_error}", file=_sys.stderr)
        raise SystemExit(2)

__all__ = ["SataConfig", "SataPolicy", "make_sata_pre_post_processors"]
