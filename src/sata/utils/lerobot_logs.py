"""One line instead of LeRobot's torchcodec traceback.

LeRobot 0.6.1 picks its video decoder each time it opens a dataset (``get_safe_default_video_backend``): it
imports torchcodec, which cannot load without a system FFmpeg (PyAV's bundled FFmpeg is not enough), and logs
the whole loading traceback, one per FFmpeg version tried, before falling back to PyAV, on every open, in
every process. Nothing is wrong (PyAV decodes the same videos), so this filter on that logger turns the first
such warning of a process into one line and drops the rest. Installed by ``import sata``.
"""

from __future__ import annotations

import logging

LOGGER = "lerobot.utils.import_utils"
MESSAGE = (
    "torchcodec cannot be loaded here (it needs a system FFmpeg); LeRobot decodes videos with PyAV instead, "
    "which is fine (see the README, 'torchcodec')"
)


class OneLineTorchcodecWarning(logging.Filter):
    def __init__(self) -> None:
        super().__init__()
        self.said = False

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        if "torchcodec" not in text or "pyav" not in text:
            return True
        if self.said:
            return False
        self.said = True
        record.msg, record.args = MESSAGE, ()
        return True


def install() -> None:
    logger = logging.getLogger(LOGGER)
    if not any(isinstance(f, OneLineTorchcodecWarning) for f in logger.filters):
        logger.addFilter(OneLineTorchcodecWarning())
