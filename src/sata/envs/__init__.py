"""The simulated tasks (gymnasium environments) and their scripted experts.

``sata.envs.make("usb_insert")`` builds one; they are also registered with gymnasium as ``sata/<task>-v0``.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym

from sata.envs.base import SataEnv, TaskConfig, TaskEvents


def _usb():
    from sata.envs.usb_insert import UsbInsertEnv

    return UsbInsertEnv


def _card():
    from sata.envs.card_slide import CardSlideEnv

    return CardSlideEnv


def _mate():
    from sata.envs.usb_mate import UsbMateEnv

    return UsbMateEnv


def _bulb():
    from sata.envs.bulb_install import BulbInstallEnv

    return BulbInstallEnv


# In the paper's order: USB-C (the one-handed insertion first), bulb installation, card sliding, then the
# bimanual USB-C mating (last, so that the first three keep their place in every table built before it).
REGISTRY: dict[str, Callable[[], type[SataEnv]]] = {"usb_insert": _usb, "bulb_install": _bulb, "card_slide": _card,
                                                     "usb_mate": _mate}  # fmt: skip
TASKS: tuple[str, ...] = tuple(REGISTRY)


def task_class(task: str) -> type[SataEnv]:
    if task not in REGISTRY:
        raise ValueError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")
    return REGISTRY[task]()


def make(task: str, **overrides) -> SataEnv:
    """A task environment; ``overrides`` replace fields of the task's config (e.g. ``episode_s=5``)."""
    return task_class(task)(**overrides)


for _name in TASKS:
    gym.register(id=f"sata/{_name}-v0", entry_point=lambda _n=_name, **kw: make(_n, **kw))

__all__ = ["REGISTRY", "TASKS", "SataEnv", "TaskConfig", "TaskEvents", "make", "task_class"]
