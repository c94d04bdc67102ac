"""RelabelRewards through the Python client (Session.relabel), the uncertainty fields of every
reward, the wrappers' info keys and the FrameReplayBuffer helper, against a real
ar3l-reward-server (plus an in-process fake server for what a real one never does)."""

from __future__ import annotations

import concurrent.futures
import time
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

import grpc
import numpy as np
import pytest

import ar3l
import ar3l.wrappers
from ar3l.wrappers import AR3LRewardWrapper, AR3LVecEnvWrapper, TerminalFrameWrapper
from ar3l_pb.v1 import common_pb2, reward_service_pb2, reward_service_pb2_grpc
from toy_envs import POSITIONS, DotEnv, ToyDummyVecEnv, dot_frame, png_bytes

FLOAT_ARRAYS = ar3l.REWARD_ARRAYS  # absolute, relative, dual, absolute_std, ..., absolute_term
UNCERTAINTY = (
    "absolute_std",
    "relative_p_forward",
    "relative_p_backward",
    "relative_std_forward",
    "relative_std_backward",
)
INFO_KEYS = {
    ar3l.wrappers.INFO_ABSOLUTE: "absolute",
    ar3l.wrappers.INFO_RELATIVE: "relative",
    ar3l.wrappers.INFO_DUAL: "dual",
    ar3l.wrappers.INFO_ABSOLUTE_STD: "absolute_std",
    ar3l.wrappers.INFO_RELATIVE_STD_FORWARD: "relative_std_forward",
    ar3l.wrappers.INFO_RELATIVE_STD_BACKWARD: "relative_std_backward",
    ar3l.wrappers.INFO_RELATIVE_P_FORWARD: "relative_p_forward",
    ar3l.wrappers.INFO_RELATIVE_P_BACKWARD: "relative_p_backward",
    ar3l.wrappers.INFO_ABSOLUTE_TERM: "absolute_term",
}

Obs = Tuple[str, str, int, Any]  # env id, episode id, step, frame


# ---- helpers -----------------------------------------------------------------------------------


def expect_error(code: grpc.StatusCode, fn: Any, *args: Any, **kwargs: Any) -> ar3l.AR3LError:
    with pytest.raises(ar3l.AR3LError) as info:
        fn(*args, **kwargs)
    assert info.value.code == code, f"expected {code}, got {info.value!r}"
    return info.value


def live_rewards(
    session: ar3l.Session, plan: Sequence[Obs], sizes: Sequence[int]
) -> Dict[str, Any]:
    """The plan sent through ComputeRewards in consecutive requests of `sizes` observations
    (the rest in a last one); the results joined (arrays, version, errors)."""
    batches = []
    start = 0
    bounds = []
    for size in sizes:
        bounds.append((start, min(start + size, len(plan))))
        start = bounds[-1][1]
    if start < len(plan):
        bounds.append((start, len(plan)))
    for a, b in bounds:
        part = plan[a:b]
        batches.append(
            session.compute_rewards(
                [o[3] for o in part],
                steps=[o[2] for o in part],
                env_ids=[o[0] for o in part],
                episode_ids=[o[1] for o in part],
            )
        )
    out: Dict[str, Any] = {
        name: np.concatenate([getattr(b, name) for b in batches]) for name in FLOAT_ARRAYS
    }
    out["model_version"] = np.concatenate([b.model_version for b in batches])
    out["errors"] = [e for b in batches for e in b.errors]
    out["bounds"] = bounds
    return out


def relabel_plan(session: ar3l.Session, plan: Sequence[Obs], **kwargs: Any) -> ar3l.RelabelBatch:
    return session.relabel(
        [o[3] for o in plan], [o[0] for o in plan], [o[1] for o in plan], [o[2] for o in plan],
        **kwargs,
    )  # fmt: skip


def assert_same(got: np.ndarray, want: np.ndarray, name: str, atol: float = 1e-5) -> float:
    """Bitwise equal (NaN where NaN) if it holds, else within atol; returns the max |diff|
    (printed when not 0)."""
    if np.array_equal(got, want, equal_nan=True):
        return 0.0
    assert np.array_equal(np.isnan(got), np.isnan(want)), f"{name}: NaN positions differ"
    finite = ~np.isnan(want)
    diff = float(np.max(np.abs(got[finite].astype(np.float64) - want[finite])))
    print(f"{name}: not bitwise equal, max |difference| {diff:.3g}")
    np.testing.assert_allclose(got, want, atol=atol, rtol=0, err_msg=name)
    return diff


def assert_matches_live(relabelled: ar3l.RelabelBatch, live: Dict[str, Any]) -> None:
    """relative bit for bit, the other float arrays within 1e-5, the same errors."""
    assert len(relabelled) == len(live["errors"])
    ok = relabelled.ok
    assert ok.tolist() == [e is None for e in live["errors"]]
    np.testing.assert_array_equal(relabelled.relative, live["relative"])
    for name in FLOAT_ARRAYS:
        if name != "relative":
            assert_same(getattr(relabelled, name), live[name], name)
    assert np.all(live["model_version"][ok] == relabelled.model_version)


def plan_with_every_numbering_case(position_seed: int = 0) -> List[Obs]:
    """Observations of 5 envs, interleaved like a vec env's steps, covering (k = 2): steps
    t < k, an episode start after another episode, an episode joined mid-way, gaps, a
    repeated step. Frames are dot frames at varied positions (informative relative rewards
    under the trained models)."""
    rng = np.random.default_rng(position_seed)
    per_env: Dict[str, List[Tuple[str, int]]] = {
        "a": [("a0", t) for t in range(6)] + [("a1", t) for t in range(4)],  # new episode
        "b": [("b0", t) for t in (0, 1, 2, 5, 6, 9, 10)],  # gaps
        "c": [("c0", t) for t in (3, 4, 5, 6, 7)],  # joined mid-way at step 3
        "d": [("d0", t) for t in (0, 1, 1, 2, 3, 3, 4)],  # repeats
        "e": [("e0", 0), ("e0", 1), ("e1", 2), ("e1", 3), ("e1", 4)],  # new id mid-way
    }
    queues = {env: list(items) for env, items in per_env.items()}
    plan: List[Obs] = []
    while any(queues.values()):
        for env in sorted(queues):
            if queues[env]:
                episode, step = queues[env].pop(0)
                plan.append((env, episode, step, dot_frame(int(rng.integers(0, POSITIONS)))))
    return plan


# ---- equal-version consistency -----------------------------------------------------------------
@pytest.mark.parametrize("models", ["trained-1-member", "untrained-3-members", "potential"])
def test_relabel_equals_compute_rewards_at_equal_version(
    make_session: Any, trained_checkpoint: bytes, models: str
) -> None:
    if models == "trained-1-member":
        session = make_session(frozen=True)
        session.import_checkpoint(trained_checkpoint)
    elif models == "untrained-3-members":
        session = make_session(frozen=True, ensemble_size=3, seed=21)
    else:
        session = make_session(
            frozen=True, ensemble_size=3, seed=22, absolute_term="potential", potential_gamma=0.9
        )
    plan = plan_with_every_numbering_case()
    live = live_rewards(session, plan, sizes=[5, 1, 7, 3])
    assert all(e is None for e in live["errors"])
    version = int(live["model_version"][0])
    assert version == session.model_info().model_version

    # One message; small messages (envs continue across them); the same ids again (a relabel
    # call starts from an empty history, whatever the live envs of the same ids hold).
    for kwargs in (dict(), dict(chunk_frames=4), dict(chunk_frames=1)):
        relabelled = relabel_plan(session, plan, **kwargs)
        assert relabelled.model_version == version
        assert relabelled.messages == (1 if not kwargs else -(-len(plan) // kwargs["chunk_frames"]))
        assert_matches_live(relabelled, live)
    # Any encoding ComputeRewards accepts: PNG (lossless) gives the same pixels.
    mixed = [(e, ep, t, png_bytes(f) if i % 3 == 0 else f) for i, (e, ep, t, f) in enumerate(plan)]
    assert_matches_live(relabel_plan(session, mixed, chunk_frames=6), live)

    # An episode's first frame is its first occurrence in the (interleaved) plan.
    seen = set()
    first = np.zeros(len(plan), bool)
    for i, (env, episode, _, _) in enumerate(plan):
        if (env, episode) not in seen:
            seen.add((env, episode))
            first[i] = True
    assert np.all(relabelled.relative[first] == 0)
    assert np.all(relabelled.relative_p_forward[first] == 0.5)
    assert np.all(relabelled.relative_p_backward[first] == 0.5)
    assert np.all(relabelled.relative_std_forward[first] == 0)
    assert np.all(relabelled.relative_std_backward[first] == 0)
    alpha = session.config.alpha
    if models == "potential":
        gamma = session.config.potential_gamma
        assert gamma == pytest.approx(0.9)
        assert np.all(relabelled.absolute_term[first] == 0)
        # env "a", episode "a0": steps 0..5 in order, so x_prev is the previous frame.
        rows = [i for i, o in enumerate(plan) if o[1] == "a0"]
        a = relabelled.absolute[rows].astype(np.float64)
        want = (gamma * a[1:] - a[:-1]) / 2
        np.testing.assert_allclose(relabelled.absolute_term[rows][1:], want, atol=1e-5)
        # a repeated step: x_prev is the step before it (d: steps 0, 1, 1 -> both use step 0)
        d = [i for i, o in enumerate(plan) if o[0] == "d"]
        a_d = relabelled.absolute[d].astype(np.float64)
        for j in (1, 2):
            assert relabelled.absolute_term[d[j]] == pytest.approx(
                (gamma * a_d[j] - a_d[0]) / 2, abs=1e-5
            )
    else:
        np.testing.assert_array_equal(relabelled.absolute_term, relabelled.absolute)
    np.testing.assert_allclose(
        relabelled.dual,
        alpha * relabelled.absolute_term + (1 - alpha) * relabelled.relative,
        atol=1e-5,
    )
    if models == "trained-1-member":
        assert np.any(relabelled.relative != 0)  # the comparison is informative
        for name in UNCERTAINTY:  # one member: it always agrees with itself
            if name.startswith("relative_p"):
                continue
            assert np.all(getattr(relabelled, name) == 0), name


def test_relabel_chunks_many_frames_in_one_call(address: str, make_session: Any) -> None:
    """5000 frames of 84 x 84 (105 MB raw) do not fit one message: several messages of one
    call, each under the limits, all items back in order and equal to the live rewards."""
    session = make_session(frozen=True, input_width=84, input_height=84)
    n_envs, n_steps = 50, 100
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (n_envs * n_steps, 84, 84, 3), dtype=np.uint8)
    plan = [
        (f"env{i}", f"ep{i}", t, frames[t * n_envs + i])
        for t in range(n_steps)
        for i in range(n_envs)
    ]  # interleaved by step, like a vec env
    live = live_rewards(session, plan, sizes=[1000] * 5)  # 21 MB per request
    sent: List[Tuple[int, int, str, bool]] = []
    with ar3l.RewardClient(address, timeout=30.0) as client:
        original = client._stub.RelabelRewards

        def recording(requests: Iterator[Any], **kwargs: Any) -> Any:
            def tap() -> Iterator[Any]:
                for request in requests:
                    sent.append(
                        (
                            len(request.observations),
                            request.ByteSize(),
                            request.session_id,
                            request.HasField("min_model_version"),
                        )
                    )
                    yield request

            return original(tap(), **kwargs)

        client._stub.RelabelRewards = recording
        mine = client.session(session.id)
        relabelled = mine.relabel(
            frames_of(plan), [o[0] for o in plan], [o[1] for o in plan],
            np.array([o[2] for o in plan]), min_version=0,
        )  # fmt: skip
        assert relabelled.messages == len(sent) > 1
        assert sum(s[0] for s in sent) == len(plan)
        assert all(s[0] <= 4096 and s[1] <= (64 << 20) // 4 + 4096 for s in sent), sent
        assert [s[2] for s in sent] == [session.id] + [""] * (len(sent) - 1)
        assert [s[3] for s in sent] == [True] + [False] * (len(sent) - 1)
        assert_matches_live(relabelled, live)

        # By count: 4096 observations at most per message, whatever chunk_frames says.
        expect_error(grpc.StatusCode.INVALID_ARGUMENT, mine.relabel, frames[:2], "e", "x",
                     [0, 1], chunk_frames=4097)  # fmt: skip
        sent.clear()
        small = mine.relabel(frames_of(plan[:700]), [o[0] for o in plan[:700]],
                             [o[1] for o in plan[:700]], [o[2] for o in plan[:700]],
                             chunk_frames=300)  # fmt: skip
        assert [s[0] for s in sent] == [300, 300, 100]
        assert_matches_live(small, {k: v[:700] if k != "bounds" else v for k, v in live.items()})

    # By bytes: a client with 1 MiB messages sends ~256 KiB ones (12 raw 84 x 84 frames).
    with ar3l.RewardClient(address, timeout=30.0, max_message_bytes=1 << 20) as tiny:
        part = plan[:120]
        result = tiny.relabel(
            session.id, frames_of(part), [o[0] for o in part], [o[1] for o in part],
            [o[2] for o in part],
        )  # fmt: skip
        assert result.messages == 10
        assert_matches_live(result, {k: v[:120] if k != "bounds" else v for k, v in live.items()})


def frames_of(plan: Sequence[Obs]) -> np.ndarray:
    return np.stack([o[3] for o in plan])


# ---- the session's state -----------------------------------------------------------------------
def settled_stats(session: ar3l.Session, timeout: float = 10.0) -> Any:
    """The session's stats once two reads 0.3 s apart agree (the query sampler and replay
    writes run in the background)."""
    deadline = time.monotonic() + timeout
    previous = session.stats()
    while True:
        time.sleep(0.3)
        current = session.stats()
        if (current.counters, current.replay) == (previous.counters, previous.replay):
            return current
        if time.monotonic() > deadline:
            return current
        previous = current


def state_of(stats: Any) -> Dict[str, int]:
    c, r = stats.counters, stats.replay
    return dict(
        frames=c.frames,
        frame_errors=c.frame_errors,
        env_steps=c.env_steps,
        queries_sampled=c.queries_sampled,
        queries_pending=c.queries_pending,
        train_updates=c.train_updates,
        replay_episodes=r.episodes,
        replay_frames=r.frames,
        replay_bytes=r.bytes,
    )


def test_relabel_leaves_the_session_state_alone(make_session: Any) -> None:
    """Twin sessions (same seed and config) get the same live frames; one of them also gets
    relabel calls, including frames of the live env's id. Its counters, replay buffer and
    queries do not move (only relabel_* grow), and its next live reward is bit for bit the
    twin's."""
    config = dict(
        ensemble_size=3,
        seed=5,
        pairs_per_1000_steps=500,
        replay_keep_fraction=1.0,
        updates_per_1000_steps=0,
        absolute_term="potential",
    )
    twins = [make_session(**config), make_session(**config)]
    rng = np.random.default_rng(3)
    live_frames = rng.integers(0, 256, (9, 48, 48, 3), dtype=np.uint8)
    for session in twins:
        session.compute_rewards(live_frames[:5], steps=range(5), env_ids="live", episode_ids="e")
        session.compute_rewards(
            live_frames[5:8], steps=range(5, 8), env_ids="live", episode_ids="e"
        )
    relabelled, twin = twins
    before = settled_stats(relabelled)
    assert state_of(before) == state_of(settled_stats(twin))
    assert before.counters.frames == 8 and before.replay.frames == 8
    assert before.counters.relabel_calls == 0 and before.counters.relabel_frames == 0

    other = rng.integers(0, 256, (12, 48, 48, 3), dtype=np.uint8)
    calls = [
        # the live env and episode, other frames, steps up to 9 (after the live step 8 to come)
        (other[:10], "live", "e", list(range(10))),
        # the live env with another episode id
        (other[:4], "live", "other", [0, 1, 2, 3]),
        # a step back (an item error) and another env
        (other[:5], ["live"] * 3 + ["x"] * 2, "e", [6, 7, 5, 0, 1]),
    ]
    ok_total = err_total = 0
    for frames, envs, episodes, steps in calls:
        result = relabelled.relabel(frames, envs, episodes, steps)
        ok_total += int(result.ok.sum())
        err_total += len(result.failed)
    assert err_total == 1
    relabelled.relabel(other[:0], [], [], [])  # an empty call still counts as a call
    after = settled_stats(relabelled)
    assert state_of(after) == state_of(before)
    assert after.counters.relabel_calls == before.counters.relabel_calls + len(calls) + 1
    assert after.counters.relabel_frames == before.counters.relabel_frames + ok_total
    assert after.counters.relabel_frame_errors == before.counters.relabel_frame_errors + err_total
    assert state_of(after) == state_of(settled_stats(twin))
    assert relabelled.model_info().model_version == twin.model_info().model_version
    leased = relabelled.lease_queries(1000, lease_ms=60000)
    twin_leased = twin.lease_queries(1000, lease_ms=60000)
    assert len(leased) == len(twin_leased) == after.counters.queries_pending

    # The next live step: compared with the live step 6 and the live step 7 (x_prev), not
    # with anything a relabel call sent under the same env id.
    a = relabelled.compute_rewards(live_frames[8], steps=8, env_ids="live", episode_ids="e")
    b = twin.compute_rewards(live_frames[8], steps=8, env_ids="live", episode_ids="e")
    assert a.ok.all() and b.ok.all()
    for name in FLOAT_ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.relative_p_forward[0] != 0.5  # a real comparison (not an episode start)


# ---- errors ------------------------------------------------------------------------------------
def test_relabel_whole_call_errors(client: ar3l.RewardClient, frozen_session: ar3l.Session) -> None:
    frames = np.stack([dot_frame(p) for p in range(4)])
    version = frozen_session.model_info().model_version
    assert version >= 1
    ok = frozen_session.relabel(frames, "e", "x", range(4), min_version=version)
    assert ok.ok.all() and ok.model_version == version
    error = expect_error(
        grpc.StatusCode.FAILED_PRECONDITION,
        frozen_session.relabel, frames, "e", "x", range(4), min_version=version + 1,
    )  # fmt: skip
    assert str(version + 1) in error.message or str(version) in error.message, error.message
    error = expect_error(
        grpc.StatusCode.NOT_FOUND, client.relabel, "no-such-session", frames, "e", "x", range(4)
    )
    expect_error(
        grpc.StatusCode.NOT_FOUND, client.relabel, "no-such-session", frames[:0], [], [], []
    )
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, client.relabel, "", frames, "e", "x", range(4))
    # Checked by the client before sending (nothing reaches the server):
    calls = frozen_session.stats().counters.relabel_calls
    for args, fragment in [
        ((frames.astype(np.float32), "e", "x", range(4)), "frames"),
        (([frames[0], b"not an image"], "e", "x", [0, 1]), "frames[1]"),
        ((frames, "e", "x", [0, 1]), "steps: 2 values for 4 frames"),
        ((frames, "e", "x", np.array([0, 1, -2, 3])), "steps[2]"),
        ((frames, ["a"], "x", range(4)), "env_ids: 1 values for 4 frames"),
        ((frames, "e", [1.5] * 4, range(4)), "episode_ids[0]"),
    ]:
        error = expect_error(grpc.StatusCode.INVALID_ARGUMENT, frozen_session.relabel, *args)
        assert fragment in error.message, error.message
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, frozen_session.relabel, frames, "e", "x",
                 range(4), min_version=-1)  # fmt: skip
    assert frozen_session.stats().counters.relabel_calls == calls


def test_relabel_rpc_contract_on_the_wire(
    client: ar3l.RewardClient, frozen_session: ar3l.Session
) -> None:
    """What the client never sends, through the raw stub: too many observations in one
    message, a later message naming another session or setting min_model_version."""
    stub = client.stub
    metadata = client.metadata(frozen_session.id)
    pb = reward_service_pb2

    def run(messages: List[Any]) -> Tuple[grpc.StatusCode, List[Any]]:
        call = stub.RelabelRewards(iter(messages), timeout=30, metadata=metadata)
        answers = []
        try:
            for answer in call:
                answers.append(answer)
        except grpc.RpcError as error:
            return error.code(), answers
        return grpc.StatusCode.OK, answers

    def message(n: int, first: int = 0, **fields: Any) -> Any:
        request = pb.RelabelRewardsRequest(**fields)
        for step in range(first, first + n):
            frame = ar3l.to_image(dot_frame(step % 9))
            request.observations.append(
                common_pb2.Observation(env_id="e", episode_id="x", step=step, frame=frame)
            )
        return request

    code, answers = run(
        [message(3, session_id=frozen_session.id, request_id=5), message(2, 3, request_id=9)]
    )
    assert code == grpc.StatusCode.OK
    assert [a.request_id for a in answers] == [5, 9] and [len(a.items) for a in answers] == [3, 2]
    assert answers[0].model_version == answers[1].model_version >= 1
    # envs continue across messages: step 3 of env e compares with step 1 (k = 2), not a start
    assert answers[1].items[0].reward.relative_p_forward != 0.5
    code, _ = run([message(1, session_id=frozen_session.id), message(1, session_id="other")])
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    code, _ = run([message(1, session_id=frozen_session.id), message(1, min_model_version=0)])
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    code, _ = run([message(1)])  # no session id in the first message
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    tiny = pb.RelabelRewardsRequest(session_id=frozen_session.id)
    tiny.observations.extend(
        common_pb2.Observation(
            env_id="e", step=0, frame=ar3l.to_image(np.zeros((1, 1, 3), np.uint8))
        )
        for _ in range(4097)
    )
    code, _ = run([tiny])
    assert code == grpc.StatusCode.RESOURCE_EXHAUSTED


def test_relabel_per_item_errors_keep_the_other_items(frozen_session: ar3l.Session) -> None:
    """A step back and garbage frames fail alone, as they do in ComputeRewards (same codes,
    same messages, indices of the whole call); the other items are rewarded as there."""
    frames = [dot_frame(p) for p in (1, 2, 3, 4, 5, 6, 7, 8, 2, 3)]
    corrupt_png = png_bytes(frames[0])[:40]
    short_raw = common_pb2.Image(
        encoding=common_pb2.Image.RAW_RGB8, data=b"xx", width=48, height=48
    )
    plan: List[Obs] = [
        ("a", "e", 0, frames[0]),
        ("a", "e", 1, frames[1]),
        ("b", "e", 0, frames[2]),
        ("a", "e", 2, frames[3]),
        ("a", "e", 4, frames[4]),
        ("a", "e", 3, frames[5]),  # a step back: item error, history unchanged
        ("b", "e", 1, corrupt_png),  # an undecodable PNG
        ("a", "e", 5, frames[6]),
        ("b", "e", 2, short_raw),  # raw data of the wrong size
        ("b", "e", 3, frames[7]),
        ("c", "e", 0, np.zeros((0, 48, 3), np.uint8)),  # an empty frame
        ("a", "e", 6, frames[8]),
        ("b", "e", 4, frames[9]),
    ]
    live = live_rewards(frozen_session, plan, sizes=[len(plan)])  # one request: same indices
    bad = [5, 6, 8, 10]
    assert [i for i, e in enumerate(live["errors"]) if e is not None] == bad
    before = frozen_session.stats().counters
    relabelled = relabel_plan(frozen_session, plan, chunk_frames=3)
    assert relabelled.messages == 5
    assert_matches_live(relabelled, live)
    assert [e.index for e in relabelled.failed] == bad
    for error, want in zip(relabelled.failed, [live["errors"][i] for i in bad]):
        assert error.code == want.code == grpc.StatusCode.INVALID_ARGUMENT
        assert error.message.startswith(f"observations[{error.index}]"), error.message
        assert error.message == want.message
    assert np.isnan(relabelled.dual[bad]).all() and np.isnan(relabelled.absolute_std[bad]).all()
    assert np.isfinite(relabelled.dual[relabelled.ok]).all()
    after = frozen_session.stats().counters
    assert after.relabel_frames - before.relabel_frames == len(plan) - len(bad)
    assert after.relabel_frame_errors - before.relabel_frame_errors == len(bad)
    with pytest.raises(ar3l.AR3LError) as info:
        relabel_plan(frozen_session, plan, raise_on_item_error=True)
    assert [e.index for e in info.value.item_errors] == bad
    assert f"{len(bad)} of {len(plan)} observations failed" in info.value.message


# ---- uncertainty -------------------------------------------------------------------------------
def test_uncertainty_of_a_default_three_member_session(client: ar3l.RewardClient) -> None:
    """Every reward carries the ensembles' uncertainty: finite, in range, 0 / 0.5 on first
    frames, positive somewhere for 3 members of different initial weights; relative follows
    the tau rule from the two probabilities; relabel gives the same values."""
    session = client.create_session("Move the white block to the right.", seed=8, frozen=True)
    config = session.config
    assert config.ensemble_size == 3 and config.input_width == 84 and config.k == 16
    assert config.absolute_term == reward_service_pb2.SessionConfig.ABSOLUTE_TERM_LEVEL
    assert config.potential_gamma == pytest.approx(0.99)
    rng = np.random.default_rng(4)
    frames = rng.integers(0, 256, (40, 84, 84, 3), dtype=np.uint8)
    envs = [f"u{i % 2}" for i in range(40)]
    steps = [i // 2 for i in range(40)]
    batch = session.compute_rewards(frames, steps=steps, env_ids=envs, episode_ids="e")
    assert batch.ok.all()
    for name in UNCERTAINTY:
        values = getattr(batch, name)
        assert values.dtype == np.float32 and np.isfinite(values).all(), name
        assert np.all(values >= 0), name
    assert np.all(batch.absolute_std <= 1)
    assert np.all(batch.relative_p_forward <= 1) and np.all(batch.relative_p_backward <= 1)
    assert np.all(batch.relative_std_forward <= 0.5) and np.all(batch.relative_std_backward <= 0.5)
    assert np.any(batch.absolute_std > 0)
    later = np.array(steps) > 0
    assert np.any(batch.relative_std_forward[later] > 0)
    assert np.any(batch.relative_std_backward[later] > 0)
    first = ~later
    assert np.all(batch.relative_p_forward[first] == 0.5)
    assert np.all(batch.relative_std_forward[first] == 0)
    tau = config.tau
    pf, pb = batch.relative_p_forward[later], batch.relative_p_backward[later]
    worse = np.where((pf < 1 - tau) & (pb < 1 - tau), -1.0, 0.0)
    want = np.where((pf > tau) & (pb > tau), 1.0, worse)
    np.testing.assert_array_equal(batch.relative[later], want)
    np.testing.assert_array_equal(batch.absolute_term, batch.absolute)  # LEVEL
    again = session.relabel(frames, envs, "e", steps)
    for name in FLOAT_ARRAYS:
        assert_same(getattr(again, name), getattr(batch, name), name)


def test_reward_batch_without_uncertainty_is_nan() -> None:
    batch = ar3l.RewardBatch(
        np.zeros(2, np.float32), np.zeros(2, np.float32), np.zeros(2, np.float32),
        np.zeros(2, np.uint64), [None, None],
    )  # fmt: skip
    for name in UNCERTAINTY + ("absolute_term",):
        assert getattr(batch, name).shape == (2,) and np.isnan(getattr(batch, name)).all()


# ---- wrappers ----------------------------------------------------------------------------------
def test_wrapper_info_carries_uncertainty(make_session: Any) -> None:
    session = make_session(frozen=True, ensemble_size=3, seed=31)
    env = DotEnv(max_steps=4, start=3)
    wrapper = AR3LRewardWrapper(env, session, env_id="w", stream=True)
    _, info = wrapper.reset()
    infos = [info]
    batches = [wrapper.last_batch]
    for action in [1, 1, 0, 1]:
        *_, info = wrapper.step(action)
        infos.append(info)
        batches.append(wrapper.last_batch)
    wrapper.close()
    for info, batch in zip(infos, batches):
        for key, name in INFO_KEYS.items():
            assert isinstance(info[key], float) and np.isfinite(info[key]), key
            assert info[key] == float(getattr(batch, name)[0]), key
    assert infos[0][ar3l.wrappers.INFO_RELATIVE_P_FORWARD] == 0.5
    assert infos[0][ar3l.wrappers.INFO_RELATIVE_STD_FORWARD] == 0
    assert any(i[ar3l.wrappers.INFO_ABSOLUTE_STD] > 0 for i in infos)
    assert infos[0][ar3l.wrappers.INFO_ABSOLUTE_TERM] == infos[0][ar3l.wrappers.INFO_ABSOLUTE]

    # The vec wrapper: step infos and reset infos; NaN on a skipped terminal step.
    venv = ToyDummyVecEnv(
        [lambda: DotEnv(max_steps=2), lambda: TerminalFrameWrapper(DotEnv(max_steps=3))]
    )
    vec = AR3LVecEnvWrapper(venv, session, env_ids=["p", "q"], missing_terminal_frame="skip")
    vec.reset()
    assert all(set(INFO_KEYS) <= set(i) for i in vec.reset_infos)
    _, _, _, infos = vec.step(np.array([1, 1]))
    assert all(np.isfinite(i[key]) for i in infos for key in INFO_KEYS)
    _, _, dones, infos = vec.step(np.array([1, 1]))
    assert dones.tolist() == [True, False] and infos[0]["ar3l_terminal_frame_missing"]
    assert all(np.isnan(infos[0][key]) for key in INFO_KEYS)
    assert all(np.isfinite(infos[1][key]) for key in INFO_KEYS)
    assert all(np.isfinite(vec.reset_infos[0][key]) for key in INFO_KEYS)
    vec.close()


# ---- the replay helper -------------------------------------------------------------------------
def test_frame_replay_buffer_relabels_after_a_version_jump(make_session: Any) -> None:
    session = make_session(
        pairs_per_1000_steps=0, updates_per_1000_steps=0, batch_size=16, learning_rate=3e-3
    )
    buffer = ar3l.FrameReplayBuffer(40, (48, 48, 3))
    rng = np.random.default_rng(6)
    # 3 envs; env 0 runs one long episode (its early steps get evicted), envs 1, 2 several
    # short ones. Positions follow a random walk so relative rewards vary.
    positions = {i: 4 for i in range(3)}
    episode = {i: 0 for i in range(3)}
    step = {i: 0 for i in range(3)}
    live_keys: List[Tuple[str, str, int]] = []
    live_dual: List[float] = []
    for round_ in range(20):
        frames, envs, episodes, steps = [], [], [], []
        for i in range(3):
            if i > 0 and step[i] == 6:
                episode[i] += 1
                step[i] = 0
                positions[i] = int(rng.integers(0, POSITIONS))
            frames.append(dot_frame(positions[i]))
            envs.append(f"env{i}")
            episodes.append(f"env{i}/{episode[i]}")
            steps.append(step[i])
            step[i] += 1
            positions[i] = int(np.clip(positions[i] + rng.choice([-1, 1]), 0, POSITIONS - 1))
        batch = session.compute_rewards(
            np.stack(frames), steps=steps, env_ids=envs, episode_ids=episodes
        )
        slots = buffer.add(np.stack(frames), envs, episodes, steps, batch.dual, batch.model_version)
        assert slots.tolist() == [(3 * round_ + j) % 40 for j in range(3)]
        live_keys += list(zip(envs, episodes, steps))
        live_dual += batch.dual.tolist()
    assert len(buffer) == 40 and buffer.added == 60
    assert buffer.label_version == 0 and buffer.labelled_version is None
    assert buffer.relabel(session, min_jump=1) == 0  # no newer model yet

    # Labels (further right = better) and training publish version 1.
    labels = []
    while len(labels) < 48:
        a, b = (int(x) for x in rng.choice(POSITIONS, 2, replace=False))
        labels.append(ar3l.PairLabel("", dot_frame(a), dot_frame(b), int(b > a)))
    session.ingest_labels(labels, raise_on_rejected=True)
    assert session.train(60).model_version == 1
    assert buffer.relabel(session, min_jump=2) == 0  # a jump of 1 is not enough
    old = buffer.rewards.copy()
    assert buffer.relabel(session, min_jump=1) == 40
    assert buffer.labelled_version == 1 and buffer.label_version == 1
    assert np.all(buffer.model_versions == 1) and buffer.last_relabel_failed == 0
    assert not np.allclose(buffer.rewards, old, atol=1e-4)  # the new model's rewards

    # The stored rewards are what Session.relabel gives the held frames in held order ...
    order = buffer.held_order()
    keys = [(buffer.env_ids[i], buffer.episode_ids[i], int(buffer.steps[i])) for i in order]
    assert keys == sorted(keys, key=lambda k: (k[0], k[1], k[2]))
    direct = session.relabel(buffer.frames[order], buffer.env_ids[order].tolist(),
                             buffer.episode_ids[order].tolist(), buffer.steps[order])  # fmt: skip
    np.testing.assert_array_equal(buffer.rewards[order], direct.dual)
    # ... and, for episodes held from step 0, what live ComputeRewards gives under version 1.
    fresh = session.compute_rewards(
        buffer.frames[order], steps=buffer.steps[order].tolist(),
        env_ids=[f"v1-{e}" for e in buffer.env_ids[order]],
        episode_ids=buffer.episode_ids[order].tolist(),
    )  # fmt: skip
    assert_same(buffer.rewards[order], fresh.dual, "dual")
    # env0's one episode lost its first 7 steps (20 rounds x 3 envs, 40 held): it restarts at
    # its first held step, whose relabelled relative is 0 (an episode start).
    env0 = [i for i in order if buffer.env_ids[i] == "env0"]
    assert int(buffer.steps[env0[0]]) == 7
    assert direct.relative[np.flatnonzero(buffer.env_ids[order] == "env0")[0]] == 0

    # force relabels without a jump; sample draws held items.
    assert buffer.relabel(session, min_jump=100) == 0
    assert buffer.relabel(session, force=True, signal="absolute") == 40
    np.testing.assert_array_equal(buffer.rewards[order], direct.absolute)
    sample = buffer.sample(16, np.random.default_rng(0))
    assert sample.indices.shape == (16,) and np.all((0 <= sample.indices) & (sample.indices < 40))
    assert sample.frames.shape == (16, 48, 48, 3) and sample.frames.dtype == np.uint8
    np.testing.assert_array_equal(sample.rewards, buffer.rewards[sample.indices])
    np.testing.assert_array_equal(sample.steps, buffer.steps[sample.indices])
    assert np.all(sample.model_versions == 1)
    with pytest.raises(ValueError):
        buffer.relabel(session, signal="shaped")
    with pytest.raises(ValueError):
        ar3l.FrameReplayBuffer(4, (48, 48, 3)).sample(1)
    with pytest.raises(ValueError):
        buffer.add(np.zeros((48, 48, 3), np.float32), "e", "x", 0, 0.0, 0)


def test_frame_replay_buffer_ring() -> None:
    buffer = ar3l.FrameReplayBuffer(3, (2, 2, 3))
    one = np.full((2, 2, 3), 7, np.uint8)
    assert buffer.add(one, "e", "x", 0, 0.5, 2).tolist() == [0]  # a single item
    assert len(buffer) == 1 and buffer.label_version == 2
    slots = buffer.add(np.zeros((4, 2, 2, 3), np.uint8), ["a", "b", "c", "d"], "y", [1, 2, 3, 4],
                       [1.0, 2.0, 3.0, 4.0], np.array([3, 3, 3, 3], np.uint64))  # fmt: skip
    # More than the capacity: ring order a -> 1, b -> 2, c -> 0, d -> 1; the newest 3 stay.
    assert slots.tolist() == [2, 0, 1]
    assert buffer.env_ids.tolist() == ["c", "d", "b"] and buffer.added == 5
    assert buffer.rewards.tolist() == [3.0, 4.0, 2.0]
    assert buffer.add(one, "z", "y", 9, 9.0, 4).tolist() == [2]  # overwrites the oldest ("b")
    assert buffer.env_ids.tolist() == ["c", "d", "z"] and buffer.label_version == 3
    assert [buffer.env_ids[i] for i in buffer.held_order()] == ["c", "d", "z"]
    with pytest.raises(ValueError):
        buffer.add(np.zeros((2, 2, 2, 3), np.uint8), ["a"], "y", 0, 0.0, 0)
    # Reference-only frames (an episode's step 0) are held and relabelled, never sampled.
    refs = ar3l.FrameReplayBuffer(4, (2, 2, 3))
    refs.add(np.zeros((2, 2, 2, 3), np.uint8), "e", "x", [0, 1], [0.0, 1.0], 0,
             sampleable=[False, True])  # fmt: skip
    assert set(refs.sample(50, np.random.default_rng(1)).indices.tolist()) == {1}
    assert refs.held_order().tolist() == [0, 1]
    only_refs = ar3l.FrameReplayBuffer(2, (2, 2, 3))
    only_refs.add(one, "e", "x", 0, 0.0, 0, sampleable=False)
    with pytest.raises(ValueError):
        only_refs.sample(1)


# ---- the client against a fake server ----------------------------------------------------------
class _FakeRelabel(reward_service_pb2_grpc.RewardServiceServicer):
    """Answers RelabelRewards per `mode`, slowly (delay per answer), recording requests."""

    def __init__(self) -> None:
        self.mode = "ok"
        self.delay = 0.0
        self.requests: List[Tuple[int, str, bool, Optional[str]]] = []

    def RelabelRewards(self, requests: Any, context: grpc.ServicerContext) -> Any:
        metadata = dict(context.invocation_metadata())
        for n, request in enumerate(requests):
            self.requests.append(
                (len(request.observations), request.session_id,
                 request.HasField("min_model_version"), metadata.get("ar3l-session-id"))
            )  # fmt: skip
            time.sleep(self.delay)
            if self.mode == "short" and n == 1:
                return
            answer = reward_service_pb2.RelabelRewardsResponse(
                request_id=request.request_id + (1 if self.mode == "order" else 0),
                model_version=3 + (n if self.mode == "versions" else 0),
            )
            for obs in request.observations:
                item = answer.items.add()
                item.reward.absolute = obs.step
                item.reward.model_version = answer.model_version
            yield answer


@pytest.fixture
def fake_server() -> Iterator[Tuple[_FakeRelabel, str]]:
    servicer = _FakeRelabel()
    server = grpc.server(concurrent.futures.ThreadPoolExecutor(2))
    reward_service_pb2_grpc.add_RewardServiceServicer_to_server(servicer, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        yield servicer, f"127.0.0.1:{port}"
    finally:
        server.stop(None)


def test_relabel_client_checks_and_pipelining(fake_server: Tuple[_FakeRelabel, str]) -> None:
    servicer, address = fake_server
    frames = np.zeros((20, 2, 2, 3), np.uint8)
    with ar3l.RewardClient(address, timeout=10) as client:
        session = client.session("s1")
        # Pipelined: with 50 ms per answer, all 20 messages are out long before the 3rd answer.
        servicer.delay = 0.05
        produced: List[float] = []
        received: List[float] = []
        original = client._stub.RelabelRewards

        def timing(requests: Iterator[Any], **kwargs: Any) -> Any:
            def tap() -> Iterator[Any]:
                for request in requests:
                    produced.append(time.monotonic())
                    yield request

            for answer in original(tap(), **kwargs):
                received.append(time.monotonic())
                yield answer

        client._stub.RelabelRewards = timing
        result = session.relabel(frames, "e", "x", range(20), min_version=2, chunk_frames=1)
        assert result.messages == 20 and result.model_version == 3
        assert result.absolute.tolist() == list(range(20))
        assert len(produced) == 20 and produced[-1] < received[2], (produced, received)
        assert servicer.requests[0] == (1, "s1", True, "s1")
        assert all(r == (1, "", False, "s1") for r in servicer.requests[1:])
        client._stub.RelabelRewards = original
        servicer.delay = 0.0
        for mode, fragment in [
            ("order", "out of request order"),
            ("versions", "one model snapshot"),
            ("short", "unanswered"),
        ]:
            servicer.mode = mode
            error = expect_error(
                grpc.StatusCode.INTERNAL,
                session.relabel, frames, "e", "x", range(20), chunk_frames=5,
            )
            assert fragment in error.message, error.message
