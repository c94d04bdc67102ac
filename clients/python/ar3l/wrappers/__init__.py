"""Trainer wrappers that replace environment rewards with AR3L rewards.

* :class:`AR3LRewardWrapper` — a gymnasium-style ``Wrapper`` around one environment.
* :class:`AR3LVecEnvWrapper` — a stable-baselines3-style ``VecEnvWrapper`` around N envs.
* :class:`TerminalFrameWrapper` — puts the terminal frame into ``info`` before a vec env
  auto-resets, so that :class:`AR3LVecEnvWrapper` rewards the last step with it.

The classes subclass ``gymnasium.Wrapper`` / ``stable_baselines3``'s ``VecEnvWrapper`` when
those packages are installed and duck-type their API otherwise. They are loaded on first use,
so importing one does not import the other framework (stable-baselines3 imports torch).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, List

from ._common import (
    INFO_ABSOLUTE,
    INFO_ABSOLUTE_STD,
    INFO_ABSOLUTE_TERM,
    INFO_DUAL,
    INFO_EPISODE_ID,
    INFO_MODEL_VERSION,
    INFO_ORIGINAL_REWARD,
    INFO_RELATIVE,
    INFO_RELATIVE_P_BACKWARD,
    INFO_RELATIVE_P_FORWARD,
    INFO_RELATIVE_STD_BACKWARD,
    INFO_RELATIVE_STD_FORWARD,
    INFO_STEP,
    REWARD_SIGNALS,
)

if TYPE_CHECKING:  # pragma: no cover
    from .gymnasium_wrapper import AR3LRewardWrapper, TerminalFrameWrapper
    from .vec_env import AR3LVecEnvWrapper

_LAZY = {
    "AR3LRewardWrapper": "gymnasium_wrapper",
    "TerminalFrameWrapper": "gymnasium_wrapper",
    "AR3LVecEnvWrapper": "vec_env",
}

__all__ = [
    "AR3LRewardWrapper",
    "AR3LVecEnvWrapper",
    "TerminalFrameWrapper",
    "REWARD_SIGNALS",
    "INFO_ABSOLUTE",
    "INFO_ABSOLUTE_STD",
    "INFO_ABSOLUTE_TERM",
    "INFO_DUAL",
    "INFO_EPISODE_ID",
    "INFO_MODEL_VERSION",
    "INFO_ORIGINAL_REWARD",
    "INFO_RELATIVE",
    "INFO_RELATIVE_P_BACKWARD",
    "INFO_RELATIVE_P_FORWARD",
    "INFO_RELATIVE_STD_BACKWARD",
    "INFO_RELATIVE_STD_FORWARD",
    "INFO_STEP",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{module}", __name__), name)


def __dir__() -> List[str]:
    return sorted(set(globals()) | set(__all__))
