"""The trainer wrappers over toy envs (gymnasium and stable-baselines3 APIs) against a real
ar3l-reward-server: rewards replaced, original kept, episode/step numbering, auto-reset."""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any, Dict, List, Optional, Tuple

import grpc
import numpy as np
import pytest

import ar3l
import ar3l.wrappers
from ar3l.wrappers import AR3LRewardWrapper, AR3LVecEnvWrapper, TerminalFrameWrapper
from conftest import RecordingSession
from toy_envs import DotEnv, ToyDummyVecEnv, base_env, dot_frame

Key = Tuple[str, str, int]  # (env id, episode id, step)


def reference_rewards(
    session: ar3l.Session, episodes: Dict[Tuple[str, str], List[int]]
) -> Dict[Key, Tuple[float, float, float]]:
    """(absolute, relative, dual) of every (env, episode, step), computed directly: each
    episode's positions sent as steps 0, 1, 2, ... under an env id of its own."""
    out: Dict[Key, Tuple[float, float, float]] = {}
    for n, ((env, episode), positions) in enumerate(sorted(episodes.items())):
        batch = session.compute_rewards(
            [dot_frame(p) for p in positions],
            steps=range(len(positions)),
            env_ids=f"reference-{n}",
            episode_ids="r",
            raise_on_item_error=True,
        )
        for t in range(len(positions)):
            out[(env, episode, t)] = (
                float(batch.absolute[t]),
                float(batch.relative[t]),
                float(batch.dual[t]),
            )
    return out


def observed(info: Dict[str, Any], env: str) -> Tuple[Key, Tuple[float, float, float]]:
    key = (env, info["ar3l_episode_id"], info["ar3l_step"])
    return key, (info["ar3l_absolute"], info["ar3l_relative"], info["ar3l_dual"])


def assert_same_rewards(
    got: Dict[Key, Tuple[float, float, float]], want: Dict[Key, Tuple[float, float, float]]
) -> None:
    assert sorted(got) == sorted(want)
    for key in want:
        (ga, gr, gd), (wa, wr, wd) = got[key], want[key]
        assert gr == wr, f"relative of {key}: {gr} != {wr}"
        assert ga == pytest.approx(wa, abs=1e-5) and gd == pytest.approx(wd, abs=1e-5), key


# ---- gymnasium-style wrapper -------------------------------------------------------------------
@pytest.mark.parametrize(
    "signal, use_stream", [("dual", False), ("relative", True), ("absolute", False)]
)
def test_gym_wrapper(frozen_session: ar3l.Session, signal: str, use_stream: bool) -> None:
    recorder = RecordingSession(frozen_session)
    env = DotEnv(max_steps=5, start=4)
    wrapper = AR3LRewardWrapper(
        env, recorder, reward=signal, env_id="g0", ground_truth_key="progress", stream=use_stream
    )
    assert wrapper.unwrapped is env and wrapper.max_steps == 5  # attributes forward
    got: Dict[Key, Tuple[float, float, float]] = {}
    env_rewards: List[float] = []

    obs, info = wrapper.reset(seed=1)
    assert wrapper.episode_id == "g0/0" and info["ar3l_step"] == 0 and info["ar3l_relative"] == 0
    assert "original_env_rew" not in info and info["progress"] == 4.0
    key, value = observed(info, "g0")
    got[key] = value
    for action in [1, 1, 0, 1, 1]:  # positions 5, 6, 5, 6, 7; truncated at step 5
        obs, reward, terminated, truncated, info = wrapper.step(action)
        key, value = observed(info, "g0")
        got[key] = value
        assert reward == info[f"ar3l_{signal}"] and isinstance(reward, float)
        assert info["original_env_rew"] == 10.0 * env.position + env.t
        env_rewards.append(info["original_env_rew"])
        assert info["ar3l_model_version"] == frozen_session.model_info().model_version
    assert truncated and not terminated and wrapper.episode_step == 5

    obs, info = wrapper.reset(options={"start": 1})  # a new episode, started at position 1
    assert wrapper.episode_id == "g0/1" and wrapper.episode_step == 0
    key, value = observed(info, "g0")
    got[key] = value
    for action in [1, 1, 1]:  # positions 2, 3, 4
        obs, reward, terminated, truncated, info = wrapper.step(action)
        key, value = observed(info, "g0")
        got[key] = value
        env_rewards.append(info["original_env_rew"])

    # What the server was sent: one observation per reset/step, numbered as documented.
    history = env.history
    sent = [(o["env_id"], o["episode_id"], o["step"], o["position"]) for o in recorder.observations]
    assert sent == [("g0", f"g0/{episode}", t, position) for episode, t, position in history]
    assert [len(r) for r in recorder.requests] == [1] * len(history)
    assert [o["ground_truth"] for o in recorder.observations] == [float(p) for _, _, p in history]
    step_rewards = iter(env_rewards)
    assert [o["env_reward"] for o in recorder.observations] == [
        None if t == 0 else next(step_rewards) for _, t, _ in history
    ]

    # What the server answered equals rewards computed directly for the same numbering.
    episodes: Dict[Tuple[str, str], List[int]] = {}
    for episode, t, position in history:
        episodes.setdefault(("g0", f"g0/{episode}"), []).append(position)
    want = reference_rewards(frozen_session, episodes)
    assert_same_rewards(got, want)
    assert any(v[1] != 0 for v in want.values())  # the relative rewards are informative

    counters = frozen_session.stats().counters
    assert counters.frames == 2 * len(history)  # the wrapper's and the reference's
    assert counters.env_reward_frames == len(env_rewards)
    assert counters.env_reward_sum == pytest.approx(sum(env_rewards))
    wrapper.close()
    assert env.closed


def test_gym_wrapper_errors(frozen_session: ar3l.Session, client: ar3l.RewardClient) -> None:
    with pytest.raises(ValueError):
        AR3LRewardWrapper(DotEnv(), frozen_session, reward="shaped")
    wrapper = AR3LRewardWrapper(DotEnv(), frozen_session)
    with pytest.raises(ar3l.AR3LError) as info:
        wrapper.step(1)
    assert info.value.code == grpc.StatusCode.FAILED_PRECONDITION
    assert wrapper.env_id.startswith("env-")
    assert wrapper.env_id != AR3LRewardWrapper(DotEnv(), frozen_session).env_id

    blind = AR3LRewardWrapper(DotEnv(render_mode=None), frozen_session)
    with pytest.raises(ar3l.AR3LError) as info:
        blind.reset()
    assert info.value.code == grpc.StatusCode.FAILED_PRECONDITION
    assert "render_mode" in info.value.message

    gone = AR3LRewardWrapper(DotEnv(), client.session("no-such-session"))
    with pytest.raises(ar3l.AR3LError) as info:
        gone.reset()
    assert info.value.code == grpc.StatusCode.NOT_FOUND

    empty = np.zeros((0, 4, 3), np.uint8)
    wide = AR3LRewardWrapper(DotEnv(), frozen_session, render_fn=lambda env: empty)
    with pytest.raises(ar3l.AR3LError) as info:  # a per-item error raises: no made-up reward
        wide.reset()
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT and info.value.item_errors


def test_terminal_frame_wrapper() -> None:
    env = DotEnv(max_steps=2, start=6)
    wrapper = TerminalFrameWrapper(env)
    wrapper.reset()
    _, _, terminated, truncated, info = wrapper.step(1)
    assert not (terminated or truncated) and "terminal_frame" not in info
    _, _, terminated, truncated, info = wrapper.step(1)  # reaches position 8: terminated
    assert terminated and np.array_equal(info["terminal_frame"], dot_frame(8))
    wrapper.reset()
    wrapper.step(0)
    _, _, terminated, truncated, info = wrapper.step(0)  # max_steps: truncated
    assert truncated and np.array_equal(info["terminal_frame"], dot_frame(4))
    custom = TerminalFrameWrapper(DotEnv(max_steps=1), key="last", render_fn=lambda e: dot_frame(0))
    custom.reset()
    assert np.array_equal(custom.step(1)[4]["last"], dot_frame(0))


# ---- stable-baselines3-style VecEnv wrapper ----------------------------------------------------
ACTIONS = [
    [1, 1, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1], [1, 1, 1],
    [0, 1, 0], [1, 1, 1], [1, 0, 1], [1, 1, 0], [1, 1, 1],
]  # fmt: skip
Rewards = Dict[Key, Tuple[float, float, float]]


def make_venv(terminal_frames: bool = True, **env_kwargs: Any) -> ToyDummyVecEnv:
    """3 envs whose episodes end at different steps (truncation after 3 / 5 steps, and
    termination on reaching position 8)."""
    specs = [dict(max_steps=3, start=4), dict(max_steps=9, start=6), dict(max_steps=5, start=1)]

    def factory(spec: Dict[str, Any]) -> Any:
        def make() -> Any:
            env = DotEnv(**spec, **env_kwargs)
            return TerminalFrameWrapper(env) if terminal_frames else env

        return make

    return ToyDummyVecEnv([factory(s) for s in specs])


def run_vec(wrapper: AR3LVecEnvWrapper) -> Tuple[Rewards, List[Any]]:
    """Runs ACTIONS; returns the rewards seen per (env, episode, step) and the step results."""
    got: Dict[Key, Tuple[float, float, float]] = {}
    steps: List[Any] = []
    obs = wrapper.reset()
    assert obs.shape[0] == 3
    for i, info in enumerate(wrapper.reset_infos):
        assert info["ar3l_step"] == 0 and info["ar3l_relative"] == 0
        key, value = observed(info, wrapper.env_ids[i])
        got[key] = value
    for actions in ACTIONS:
        result = wrapper.step(np.array(actions))
        obs, rewards, dones, infos = result
        assert rewards.dtype == np.float32 and rewards.shape == (3,)
        for i in range(3):
            key, value = observed(infos[i], wrapper.env_ids[i])
            got[key] = value
            assert rewards[i] == np.float32(infos[i][f"ar3l_{wrapper.reward_signal}"])
            if dones[i]:
                reset_info = wrapper.reset_infos[i]
                assert reset_info["ar3l_step"] == 0
                assert reset_info["ar3l_episode_id"] == wrapper.episode_ids[i] != key[1]
                key, value = observed(reset_info, wrapper.env_ids[i])
                got[key] = value
        steps.append(result)
    return got, steps


def expected_observations(
    venv: ToyDummyVecEnv, env_ids: List[str]
) -> Dict[str, List[Tuple[str, int, int]]]:
    """Per env id: (episode id, step, position) of every state the env went through."""
    return {
        env_ids[i]: [(f"{env_ids[i]}/{e}", t, p) for e, t, p in base_env(env).history]
        for i, env in enumerate(venv.envs)
    }


def sent_states(recorder: RecordingSession, env_id: str) -> List[Tuple[str, int, int]]:
    """(episode id, step, position) of every observation sent for env_id, in order."""
    return [
        (o["episode_id"], o["step"], o["position"])
        for o in recorder.observations
        if o["env_id"] == env_id
    ]


@pytest.mark.parametrize("use_stream", [False, True])
def test_vec_wrapper_auto_reset(frozen_session: ar3l.Session, use_stream: bool) -> None:
    recorder = RecordingSession(frozen_session)
    venv = make_venv()
    wrapper = AR3LVecEnvWrapper(
        venv, recorder, env_ids=["v0", "v1", "v2"], ground_truth_key="progress", stream=use_stream
    )
    got, steps = run_vec(wrapper)

    # One request per reset/step; per env, every state exactly once and in order: the
    # terminal frame as the last step of its episode, then the next episode's first frame.
    assert len(recorder.requests) == 1 + len(ACTIONS)
    want = expected_observations(venv, wrapper.env_ids)
    for env_id, states in want.items():
        assert sent_states(recorder, env_id) == states, env_id
    for o in recorder.observations:
        assert o["ground_truth"] == float(o["position"])

    dones = np.array([s[2] for s in steps])
    assert dones.sum(axis=0).tolist() == [3, 3, 2]  # truncations (0, 2) and terminations (1)
    # On every done step the terminal state differs from the next episode's first state, so a
    # frame rendered after the auto-reset would have been caught above.
    for step_index, (obs, rewards, done, infos) in enumerate(steps):
        for i in np.flatnonzero(done):
            assert infos[i]["terminal_observation"][0] != obs[i][0]
            assert infos[i]["TimeLimit.truncated"] == (i != 1)
            assert infos[i]["ar3l_step"] >= 2
        for i in range(3):
            env_reward = 10.0 * infos[i]["progress"] + infos[i]["t"]
            assert infos[i]["original_env_rew"] == pytest.approx(env_reward)
    # Within a request, a finished env's terminal frame comes right before its new first frame.
    for request in recorder.requests[1:]:
        for a, b in zip(request, request[1:]):
            if a["env_id"] == b["env_id"]:
                assert b["step"] == 0 and a["step"] > 0 and a["episode_id"] != b["episode_id"]
                assert a["env_reward"] is not None and b["env_reward"] is None

    episodes: Dict[Tuple[str, str], List[int]] = {}
    for env_id, states in want.items():
        for episode, t, position in states:
            episodes.setdefault((env_id, episode), []).append(position)
    assert_same_rewards(got, reference_rewards(frozen_session, episodes))
    assert list(wrapper.episode_steps) == [s[-1][1] for s in want.values()]
    assert wrapper.episode_ids == [s[-1][0] for s in want.values()]
    wrapper.close()
    assert all(base_env(e).closed for e in venv.envs)


def test_vec_wrapper_missing_terminal_frame(frozen_session: ar3l.Session) -> None:
    venv = make_venv(terminal_frames=False)
    strict = AR3LVecEnvWrapper(venv, frozen_session)
    strict.reset()
    strict.step(np.array(ACTIONS[0]))
    with pytest.raises(ar3l.AR3LError) as info:
        strict.step(np.array(ACTIONS[1]))  # env 1 reaches position 8: terminated
    assert info.value.code == grpc.StatusCode.FAILED_PRECONDITION
    assert "TerminalFrameWrapper" in info.value.message

    recorder = RecordingSession(frozen_session)
    venv = make_venv(terminal_frames=False)
    lenient = AR3LVecEnvWrapper(
        venv, recorder, missing_terminal_frame="skip", env_ids=["a", "b", "c"]
    )
    lenient.reset()
    for actions in ACTIONS[:3]:
        _, rewards, dones, infos = lenient.step(np.array(actions))
    assert dones.tolist() == [True, False, False]
    assert rewards[0] == 0.0 and infos[0]["ar3l_terminal_frame_missing"]
    assert np.isnan(infos[0]["ar3l_dual"]) and infos[0]["original_env_rew"] == 10.0 * 5 + 3
    assert "ar3l_terminal_frame_missing" not in infos[1]
    sent = [(o["episode_id"], o["step"]) for o in recorder.observations if o["env_id"] == "a"]
    assert sent == [("a/0", 0), ("a/0", 1), ("a/0", 2), ("a/1", 0)]  # no terminal step 3
    assert lenient.reset_infos[0]["ar3l_episode_id"] == "a/1"


def test_vec_wrapper_pixel_observations(frozen_session: ar3l.Session) -> None:
    """frames="obs": observations are the frames, the terminal one from terminal_observation
    (no rendering at all: render_mode is None)."""
    recorder = RecordingSession(frozen_session)
    venv = make_venv(terminal_frames=False, pixel_obs=True, render_mode=None)
    wrapper = AR3LVecEnvWrapper(venv, recorder, frames="obs", env_ids=["p0", "p1", "p2"])
    got, _ = run_vec(wrapper)
    want = expected_observations(venv, wrapper.env_ids)
    episodes: Dict[Tuple[str, str], List[int]] = {}
    for env_id, states in want.items():
        assert sent_states(recorder, env_id) == states, env_id
        for episode, t, position in states:
            episodes.setdefault((env_id, episode), []).append(position)
    assert all(base_env(e).renders == [] for e in venv.envs)
    assert_same_rewards(got, reference_rewards(frozen_session, episodes))


def test_vec_wrapper_errors(frozen_session: ar3l.Session) -> None:
    with pytest.raises(ValueError):
        AR3LVecEnvWrapper(make_venv(), frozen_session, env_ids=["a", "a", "b"])
    with pytest.raises(ValueError):
        AR3LVecEnvWrapper(make_venv(), frozen_session, frames="pixels")
    with pytest.raises(ValueError):
        AR3LVecEnvWrapper(make_venv(), frozen_session, missing_terminal_frame="zero")
    wrapper = AR3LVecEnvWrapper(make_venv(), frozen_session)
    assert len(set(wrapper.env_ids)) == 3 and wrapper.episode_ids == []
    with pytest.raises(ar3l.AR3LError) as info:
        wrapper.step(np.array([1, 1, 1]))
    assert info.value.code == grpc.StatusCode.FAILED_PRECONDITION

    with pytest.warns(UserWarning):  # DummyVecEnv warns and returns None images
        with pytest.raises(ar3l.AR3LError) as info:
            AR3LVecEnvWrapper(make_venv(render_mode=None), frozen_session).reset()
    assert info.value.code == grpc.StatusCode.FAILED_PRECONDITION
    assert "render_mode" in info.value.message

    with pytest.raises(ar3l.AR3LError) as info:
        AR3LVecEnvWrapper(make_venv(), frozen_session, frames="obs").reset()  # obs are not frames
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT
    # Forwarding of the VecEnv API to the wrapped vec env.
    assert wrapper.get_attr("max_steps") == [3, 9, 5]
    assert wrapper.env_method("render")[0].shape == (48, 48, 3)
    assert wrapper.num_envs == 3 and wrapper.unwrapped is wrapper.venv


# ---- the framework base classes ----------------------------------------------------------------
def _fake_gymnasium() -> types.ModuleType:
    """gymnasium's Env/Wrapper as far as wrappers see them (Wrapper checks isinstance(env, Env))."""
    module = types.ModuleType("gymnasium")

    class Env:
        pass

    class Wrapper(Env):
        def __init__(self, env: Any) -> None:
            assert isinstance(env, Env), f"Expected env to be a gymnasium.Env but got {type(env)}"
            self.env = env

        def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> Any:
            return self.env.reset(seed=seed, options=options)

        def step(self, action: Any) -> Any:
            return self.env.step(action)

        def render(self) -> Any:
            return self.env.render()

        def close(self) -> Any:
            return self.env.close()

        @property
        def unwrapped(self) -> Any:
            return self.env.unwrapped

        @property
        def render_mode(self) -> Any:
            return self.env.render_mode

        @property
        def observation_space(self) -> Any:
            return self.env.observation_space

        @property
        def action_space(self) -> Any:
            return self.env.action_space

        @property
        def metadata(self) -> Any:
            return self.env.metadata

    module.Env = Env
    module.Wrapper = Wrapper
    return module


def _fake_sb3() -> Dict[str, types.ModuleType]:
    """SB3's VecEnv/VecEnvWrapper constructors and attribute lookup, as in SB3 2.x."""
    import abc
    import inspect

    class VecEnv(abc.ABC):
        def __init__(self, num_envs: int, observation_space: Any, action_space: Any) -> None:
            self.num_envs = num_envs
            self.observation_space = observation_space
            self.action_space = action_space
            self.reset_infos: List[Dict[str, Any]] = [{} for _ in range(num_envs)]
            self._seeds: List[Optional[int]] = [None for _ in range(num_envs)]
            render_modes = self.get_attr("render_mode")
            self.render_mode = render_modes[0]

        @abc.abstractmethod
        def reset(self) -> Any: ...

        @abc.abstractmethod
        def step_wait(self) -> Any: ...

        def step(self, actions: Any) -> Any:
            self.step_async(actions)
            return self.step_wait()

    class VecEnvWrapper(VecEnv):
        def __init__(
            self, venv: Any, observation_space: Any = None, action_space: Any = None
        ) -> None:
            self.venv = venv
            super().__init__(
                num_envs=venv.num_envs,
                observation_space=observation_space or venv.observation_space,
                action_space=action_space or venv.action_space,
            )
            self.class_attributes = dict(inspect.getmembers(self.__class__))

        def step_async(self, actions: Any) -> None:
            self.venv.step_async(actions)

        def get_images(self) -> Any:
            return self.venv.get_images()

        def get_attr(self, attr_name: str, indices: Any = None) -> Any:
            return self.venv.get_attr(attr_name, indices)

        def close(self) -> Any:
            return self.venv.close()

        def __getattr__(self, name: str) -> Any:
            all_attributes = self.__dict__.copy()
            all_attributes.update(self.class_attributes)  # recursion if read before __init__
            if name in all_attributes:
                return getattr(self, name)
            return getattr(self.venv, name)

    root = types.ModuleType("stable_baselines3")
    common = types.ModuleType("stable_baselines3.common")
    vec_env = types.ModuleType("stable_baselines3.common.vec_env")
    vec_env.VecEnv = VecEnv
    vec_env.VecEnvWrapper = VecEnvWrapper
    root.common = common
    common.vec_env = vec_env
    return {m.__name__: m for m in (root, common, vec_env)}


@pytest.fixture
def fake_frameworks(monkeypatch: pytest.MonkeyPatch) -> Any:
    """Installs fake gymnasium / stable_baselines3 modules and reloads the wrapper modules;
    restores the real state (and reloads again) afterwards."""
    gym = _fake_gymnasium()
    monkeypatch.setitem(sys.modules, "gymnasium", gym)
    for name, module in _fake_sb3().items():
        monkeypatch.setitem(sys.modules, name, module)
    gym_module = importlib.reload(importlib.import_module("ar3l.wrappers.gymnasium_wrapper"))
    vec_module = importlib.reload(importlib.import_module("ar3l.wrappers.vec_env"))
    yield gym, gym_module, vec_module
    monkeypatch.undo()
    importlib.reload(gym_module)
    importlib.reload(vec_module)


def test_wrappers_subclass_the_frameworks_when_installed(
    frozen_session: ar3l.Session, fake_frameworks: Any
) -> None:
    gym, gym_module, vec_module = fake_frameworks
    assert gym_module.HAVE_GYMNASIUM and vec_module.HAVE_SB3
    assert issubclass(gym_module.AR3LRewardWrapper, gym.Wrapper)
    assert issubclass(gym_module.TerminalFrameWrapper, gym.Wrapper)
    vec_base = sys.modules["stable_baselines3.common.vec_env"].VecEnvWrapper
    assert issubclass(vec_module.AR3LVecEnvWrapper, vec_base)
    assert ar3l.wrappers.AR3LVecEnvWrapper is vec_module.AR3LVecEnvWrapper  # lazy export

    class GymDotEnv(DotEnv, gym.Env):
        pass

    wrapper = gym_module.AR3LRewardWrapper(GymDotEnv(), frozen_session, env_id="fake")
    _, info = wrapper.reset()
    _, reward, *_, info = wrapper.step(1)
    assert reward == info["ar3l_dual"] and info["ar3l_episode_id"] == "fake/0"

    def make() -> Any:
        return gym_module.TerminalFrameWrapper(GymDotEnv(max_steps=2))

    venv = ToyDummyVecEnv([make, make])
    vec = vec_module.AR3LVecEnvWrapper(venv, frozen_session, env_ids=["x", "y"])
    assert vec.render_mode == "rgb_array" and vec.num_envs == 2
    vec.reset()
    vec.step(np.array([1, 1]))
    _, rewards, dones, infos = vec.step(np.array([1, 0]))
    assert dones.tolist() == [True, True]
    assert rewards.tolist() == [np.float32(i["ar3l_dual"]) for i in infos]
    assert [i["ar3l_step"] for i in infos] == [2, 2] and vec.episode_ids == ["x/1", "y/1"]
