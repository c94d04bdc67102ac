"""The per-frame arguments of the reward calls, checked and converted in one place.

``compute_rewards``, ``RewardStream.send``/``step`` (through :func:`ar3l.build_observations`)
and ``relabel`` take the same per-frame values: ``env_ids``, ``episode_ids``, ``steps``,
``ground_truth``, ``env_rewards``, each a single value for all frames or one per frame. The
functions here turn them into lists of n checked values; every error is an
:class:`~ar3l.AR3LError` (INVALID_ARGUMENT) naming the argument and the index, e.g.
``steps[3]: -1 is not a valid step (0..2^64-1)``.
"""

from __future__ import annotations

from typing import Any, Callable, List, Optional, Tuple

import numpy as np

from .errors import invalid_argument

UINT64_MAX = (1 << 64) - 1


def per_item(
    value: Any, n: int, name: str, default: Callable[[int], Any], convert: Callable[[Any, str], Any]
) -> List[Any]:
    """Expands `value` to n items: None -> default(i); a scalar (or str) -> n copies; a
    sequence -> its n items."""
    if value is None:
        return [default(i) for i in range(n)]
    if isinstance(value, (str, bytes, int, float, np.generic)) or (
        isinstance(value, np.ndarray) and value.ndim == 0
    ):
        item = convert(value, name)
        return [item] * n
    try:
        items = list(value)
    except TypeError:
        raise invalid_argument(
            f"{name}: expected a value or a sequence, got {type(value).__name__}"
        ) from None
    if len(items) != n:
        raise invalid_argument(f"{name}: {len(items)} values for {n} frames")
    return [convert(item, f"{name}[{i}]") for i, item in enumerate(items)]


def as_id(value: Any, where: str) -> str:
    """An env or episode id: a str as it is, an int as its decimal string."""
    if isinstance(value, str):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    raise invalid_argument(f"{where}: expected a str (or int) id, got {type(value).__name__}")


def as_step(value: Any, where: str) -> int:
    """A uint64 (a step, a request id, a model version); an integral float is accepted."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise invalid_argument(f"{where}: expected a non-negative int, got {value!r}")
    step = int(value)
    if step < 0 or step > UINT64_MAX:
        raise invalid_argument(f"{where}: {step} is not a valid step (0..2^64-1)")
    return step


def as_optional_float(value: Any, where: str) -> Optional[float]:
    """A float, or None (not sent)."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        raise invalid_argument(f"{where}: expected a float or None, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise invalid_argument(f"{where}: expected a float or None, got {value!r}")


def ids(env_ids: Any, episode_ids: Any, n: int) -> Tuple[List[str], List[str]]:
    """The env id and episode id of each of n frames. None: env ids ``"0"``, ``"1"``, ... in
    batch order; episode ids ``""``."""
    envs = per_item(env_ids, n, "env_ids", str, as_id)
    episodes = per_item(episode_ids, n, "episode_ids", lambda i: "", as_id)
    return envs, episodes


def steps_list(steps: Any, n: int) -> List[int]:
    """The step of each of n frames (required); a fast path for 1-D integer numpy arrays gives
    the same values and errors as the general one."""
    if steps is None:
        raise invalid_argument("steps: required (the index of each frame within its episode)")
    if isinstance(steps, np.ndarray) and steps.ndim == 1 and steps.dtype.kind in "iu":
        if len(steps) != n:
            raise invalid_argument(f"steps: {len(steps)} values for {n} frames")
        if n and steps.dtype.kind == "i" and int(steps.min()) < 0:
            bad = int(np.flatnonzero(steps < 0)[0])
            raise invalid_argument(
                f"steps[{bad}]: {int(steps[bad])} is not a valid step (0..2^64-1)"
            )
        return steps.astype(np.uint64).tolist()
    return per_item(steps, n, "steps", lambda i: 0, as_step)


def optional_floats(value: Any, n: int, name: str) -> List[Optional[float]]:
    """An optional float per frame (``ground_truth``, ``env_rewards``); None = not sent."""
    return per_item(value, n, name, lambda i: None, as_optional_float)
