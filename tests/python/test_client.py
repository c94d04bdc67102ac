"""The Python client against a real ar3l-reward-server: every RPC, errors, streams, auth, TLS."""

from __future__ import annotations

import concurrent.futures
import pickle
import re
import threading
import time
from pathlib import Path
from typing import Any, Dict, List, Tuple

import grpc
import numpy as np
import pytest

import ar3l
from ar3l_pb.v1 import reward_service_pb2, reward_service_pb2_grpc
from conftest import (
    AUTH_TOKEN,
    SMALL_MODELS,
    ServerProcess,
    make_test_certificates,
    running_server,
)
from toy_envs import dot_frame, png_bytes


def random_frames(n: int, seed: int, size: int = 48) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def expect_error(code: grpc.StatusCode, fn: Any, *args: Any, **kwargs: Any) -> ar3l.AR3LError:
    with pytest.raises(ar3l.AR3LError) as info:
        fn(*args, **kwargs)
    assert info.value.code == code, f"expected {code}, got {info.value!r}"
    return info.value


# ---- health and sessions -----------------------------------------------------------------------
def test_health_check(client: ar3l.RewardClient) -> None:
    client.wait_ready(10)
    assert client.health_check() == "SERVING"
    assert client.health_check("ar3l.v1.RewardService") == "SERVING"
    expect_error(grpc.StatusCode.NOT_FOUND, client.health_check, "no.such.Service")


def test_session_crud(client: ar3l.RewardClient, make_session: Any) -> None:
    session = make_session(session_id="crud-1", alpha=0.25, seed=0, frozen=True)
    assert session.id == "crud-1"
    config = session.config
    assert config.goal == "Move the white block to the right."
    assert config.alpha == pytest.approx(0.25)
    assert config.HasField("seed") and config.seed == 0  # explicit 0 is sent, not "unset"
    assert config.frozen and config.k == 2 and config.input_width == 48
    assert config.HasField("pairs_per_1000_steps")  # defaults filled in by the server
    assert config.pairs_per_1000_steps == 50
    assert session.info.model_version == 0

    fetched = client.get_session("crud-1")
    assert fetched == session and fetched.info.config == config
    assert fetched.info.created_unix_ms == session.info.created_unix_ms > 0
    assert "crud-1" in [s.id for s in client.list_sessions()]

    handle = client.session("crud-1")  # no call until info is needed
    assert handle.config == config

    expect_error(grpc.StatusCode.ALREADY_EXISTS, make_session, session_id="crud-1")
    session.delete()
    error = expect_error(grpc.StatusCode.NOT_FOUND, client.get_session, "crud-1")
    assert "crud-1" in error.message
    expect_error(grpc.StatusCode.NOT_FOUND, client.delete_session, "crud-1")
    expect_error(grpc.StatusCode.NOT_FOUND, handle.refresh)
    assert "crud-1" not in [s.id for s in client.list_sessions()]


def test_client_chosen_ids_and_pages(client: ar3l.RewardClient, make_session: Any) -> None:
    created = {make_session(frozen=True).id for _ in range(3)}
    assert all(created) and len(created) == 3
    # Named by the client, so that a session-routing proxy can hash even the CreateSession call.
    assert all(re.fullmatch(r"s-[0-9a-f]{16}", i) for i in created), created
    page, token = client.list_sessions_page(page_size=1)
    assert len(page) == 1 and token
    paged = client.list_sessions(page_size=2)
    ids = [s.id for s in paged]
    assert ids == sorted(ids) and len(ids) == len(set(ids))
    assert created <= set(ids)
    assert ids == [s.id for s in client.list_sessions()]  # same result with the default page
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, client.list_sessions_page, page_size=1001)


def test_create_session_errors(client: ar3l.RewardClient, make_session: Any) -> None:
    error = expect_error(grpc.StatusCode.INVALID_ARGUMENT, make_session, tau=0.3)
    assert "config.tau" in error.message
    error = expect_error(grpc.StatusCode.INVALID_ARGUMENT, make_session, input_width=2000)
    assert error.message.startswith("config") and "2000x48" in error.message
    error = expect_error(grpc.StatusCode.INVALID_ARGUMENT, make_session, input_width=20)
    assert error.message.startswith("config") and "20x48" in error.message
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, make_session, session_id="bad id!")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, client.create_session, "")  # no goal
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, client.create_session, "two\nlines")
    # Checked by the client before sending:
    error = expect_error(grpc.StatusCode.INVALID_ARGUMENT, make_session, no_such_field=1)
    assert "config.no_such_field" in error.message
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, make_session, k="many")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, make_session, query_image_encoding="gif")
    jpeg = make_session(query_image_encoding="jpeg", frozen=True)
    assert jpeg.config.query_image_encoding == ar3l.common_pb2.Image.JPEG


# ---- rewards -----------------------------------------------------------------------------------
def test_compute_rewards_batch_and_single_frame(make_session: Any) -> None:
    session = make_session(frozen=True)
    frames = random_frames(4, seed=1)
    batch = session.compute_rewards(frames, steps=0, env_ids=["a", "b", "c", "d"], request_id=77)
    assert len(batch) == 4 and batch.request_id == 77
    assert batch.absolute.dtype == np.float32 and batch.model_version.dtype == np.uint64
    assert batch.ok.all() and batch.errors == [None] * 4 and batch.failed == []
    assert np.all(np.abs(batch.absolute) <= 1)
    assert np.all(batch.relative == 0)  # every frame is the first of its episode
    np.testing.assert_allclose(batch.dual, 0.5 * batch.absolute + 0.5 * batch.relative, atol=1e-6)
    assert np.all(batch.model_version == 0)
    assert len(set(batch.absolute.tolist())) == 4  # different frames, different scores

    single = session.compute_rewards(frames[2], steps=0, env_ids="e")  # one (H, W, 3) frame
    assert len(single) == 1
    assert single.absolute[0] == pytest.approx(batch.absolute[2], abs=1e-5)

    # One env contributing consecutive steps, as a sequence of frames of mixed kinds/sizes.
    big = np.kron(frames[1], np.ones((2, 2, 1), dtype=np.uint8))  # 96x96, resized by the server
    mixed = session.compute_rewards(
        [frames[0], png_bytes(frames[1]), ar3l.to_image(frames[2]), big],
        steps=[0, 1, 2, 3],
        env_ids="seq",
        episode_ids="ep",
    )
    assert mixed.ok.all()
    np.testing.assert_allclose(mixed.absolute[:3], batch.absolute[:3], atol=1e-5)  # PNG lossless
    assert abs(mixed.absolute[3] - batch.absolute[1]) < 0.05  # same picture, area-resized


def test_client_rejects_unsendable_frames(make_session: Any) -> None:
    session = make_session(frozen=True)
    good = random_frames(1, seed=2)[0]
    cases: List[Tuple[Any, str]] = [
        (good.astype(np.float32), "dtype float32"),
        (np.zeros((48, 48, 4), np.uint8), "(48, 48, 4)"),
        (np.zeros((48, 48), np.uint8), "shape (48, 48)"),
        ([good, b"not an image"], "frames[1]"),
        ([good, "a string"], "frames[1]"),
    ]
    for frames, fragment in cases:
        error = expect_error(
            grpc.StatusCode.INVALID_ARGUMENT, session.compute_rewards, frames, steps=0
        )
        assert fragment in error.message, error.message
    for kwargs, fragment in [
        (dict(steps=-1), "steps"),
        (dict(steps=None), "steps"),
        (dict(steps=[0, 1, 2]), "steps: 3 values for 2 frames"),
        (dict(steps=0, env_ids=["a"]), "env_ids: 1 values for 2 frames"),
        (dict(steps=0, env_ids=[1.5, 2.5]), "env_ids[0]"),
    ]:
        error = expect_error(
            grpc.StatusCode.INVALID_ARGUMENT,
            session.compute_rewards,
            np.stack([good, good]),
            **kwargs,
        )
        assert fragment in error.message, error.message
    assert session.refresh().info.counters.frames == 0  # nothing was sent


def test_per_item_errors(make_session: Any) -> None:
    session = make_session(frozen=True)
    frames = random_frames(3, seed=3)
    corrupt_png = png_bytes(frames[0])[:40]
    batch = session.compute_rewards(
        [frames[0], corrupt_png, frames[1], frames[2], np.zeros((0, 48, 3), np.uint8)],
        steps=[5, 0, 7, 3, 0],
        env_ids=["a", "b", "a", "a", "c"],  # env a: 5, 7, then 3 is a step back
        episode_ids="e",
        env_rewards=[1.0, 2.0, 3.0, 4.0, None],
    )
    assert batch.ok.tolist() == [True, False, True, False, False]
    assert [e.index for e in batch.failed] == [1, 3, 4]
    assert all(e.code == grpc.StatusCode.INVALID_ARGUMENT for e in batch.failed)
    assert batch.errors[1].message.startswith("observations[1].frame")
    assert "observations[3]" in batch.errors[3].message
    assert "observations[4]" in batch.errors[4].message
    assert np.isnan(batch.absolute[[1, 3, 4]]).all() and np.isfinite(batch.absolute[[0, 2]]).all()
    assert batch.model_version[1] == 0

    with pytest.raises(ar3l.AR3LError) as info:
        session.compute_rewards(
            [frames[0], corrupt_png], steps=[0, 0], env_ids=["x", "y"], raise_on_item_error=True
        )
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert [e.index for e in info.value.item_errors] == [1]
    assert "1 of 2 observations failed" in info.value.message

    counters = session.refresh().info.counters
    assert (counters.frames, counters.frame_errors) == (3, 4)
    assert counters.env_reward_frames == 2 and counters.env_reward_sum == pytest.approx(4.0)

    nan = session.compute_rewards(frames[0], steps=0, env_ids="n", ground_truth=float("nan"))
    assert nan.errors[0].code == grpc.StatusCode.INVALID_ARGUMENT
    assert "finite" in nan.errors[0].message


def test_frame_errors_count_non_finite_values(make_session: Any) -> None:
    session = make_session(frozen=True)
    batch = session.compute_rewards(random_frames(1, seed=3), steps=0, env_rewards=float("nan"))
    assert not batch.ok[0]
    assert batch.errors[0].message == "observations[0].env_reward: must be finite"
    assert session.refresh().info.counters.frame_errors == 1


def test_whole_call_errors(client: ar3l.RewardClient, make_session: Any) -> None:
    frame = random_frames(1, seed=4)
    expect_error(
        grpc.StatusCode.NOT_FOUND, client.compute_rewards, "no-such-session", frame, steps=0
    )
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, client.compute_rewards, "", frame, steps=0)
    session = make_session(frozen=True)
    tiny = np.zeros((4097, 1, 1, 3), np.uint8)
    expect_error(grpc.StatusCode.RESOURCE_EXHAUSTED, session.compute_rewards, tiny, steps=0)


def pair_relative(session: ar3l.Session, reference: int, position: int) -> float:
    """The relative reward of dot_frame(position) versus dot_frame(reference), measured as
    step 1 of a fresh two-frame episode."""
    env = f"pair-{reference}-{position}-{np.random.default_rng().integers(1 << 60)}"
    batch = session.compute_rewards(
        [dot_frame(reference), dot_frame(position)], steps=[0, 1], env_ids=env
    )
    return float(batch.relative[1])


def test_relative_reward_follows_episode_numbering(frozen_session: ar3l.Session) -> None:
    """Through the client, the server sees the env/episode/step numbers given (k = 2); each
    check is chosen so that a wrong numbering rule would give other rewards."""
    rel = lambda ref, pos: pair_relative(frozen_session, ref, pos)  # noqa: E731
    positions = [2, 3, 4, 5, 4, 7]
    right = frozen_session.compute_rewards(
        [dot_frame(p) for p in positions], steps=range(6), env_ids="e", episode_ids="ep1"
    )
    # step 0 has no comparison; steps 1, 2 compare with the first frame; then with t - 2.
    expected = [0.0, rel(2, 3), rel(2, 4), rel(3, 5), rel(4, 4), rel(5, 7)]
    versus_previous = [0.0] + [rel(a, b) for a, b in zip(positions, positions[1:])]
    versus_first = [0.0] + [rel(positions[0], b) for b in positions[1:]]
    assert right.relative.tolist() == expected
    assert expected != versus_previous and expected != versus_first
    # A new episode id (here mid-way, at step 6) restarts the comparison; envs are separate.
    again = frozen_session.compute_rewards(
        [dot_frame(1), dot_frame(7), dot_frame(2)],
        steps=[6, 0, 1],
        env_ids=["e", "f", "f"],
        episode_ids=["ep2", "x", "x"],
    )
    assert again.relative.tolist() == [0.0, 0.0, rel(7, 2)]
    assert rel(4, 1) != 0  # what step 6 would get against step 4 of ep1
    # Step 7's frame t - 2 = 5 was never received in ep2: the episode's first frame (1) is the
    # reference; a repeated step is answered against the same reference.
    repeat = frozen_session.compute_rewards(
        [dot_frame(5), dot_frame(5)], steps=[7, 7], env_ids="e", episode_ids="ep2"
    )
    assert repeat.relative.tolist() == [rel(1, 5)] * 2
    assert rel(1, 5) != rel(7, 5)  # versus ep1's step 5
    assert np.all(right.model_version == frozen_session.model_info().model_version)


# ---- streams -----------------------------------------------------------------------------------
def test_stream_pipelined_in_request_order(frozen_session: ar3l.Session) -> None:
    rng = np.random.default_rng(5)
    plans = []
    for r in range(24):
        n = int(rng.integers(1, 5))
        envs = [f"env{int(e)}" for e in rng.choice(4, n, replace=False)]
        positions = [int(p) for p in rng.integers(0, 9, n)]
        plans.append((envs, positions))
    # Expected: the same requests, unary, under other env ids of the same frozen session.
    steps: Dict[str, int] = {}
    expected = []
    for envs, positions in plans:
        step_list = [steps.setdefault(e, -1) + 1 for e in envs]
        for e in envs:
            steps[e] += 1
        expected.append(
            frozen_session.compute_rewards(
                [dot_frame(p) for p in positions], steps=step_list, env_ids=["u-" + e for e in envs]
            )
        )
    steps.clear()
    with frozen_session.stream() as stream:
        ids = []
        for envs, positions in plans:
            step_list = [steps.setdefault(e, -1) + 1 for e in envs]
            for e in envs:
                steps[e] += 1
            frames = [dot_frame(p) for p in positions]
            ids.append(stream.send(frames, steps=step_list, env_ids=envs))
        assert ids == list(range(24)) and stream.outstanding == 24
        received = [stream.receive() for _ in plans]
        assert stream.outstanding == 0
    assert stream.finished
    assert [b.request_id for b in received] == ids
    for got, want in zip(received, expected):
        assert len(got) == len(want)
        np.testing.assert_allclose(got.absolute, want.absolute, atol=1e-5)
        assert got.relative.tolist() == want.relative.tolist()
    assert any(b.relative.any() for b in received)  # the comparison is not trivially 0


def test_stream_request_errors_and_misuse(client: ar3l.RewardClient, make_session: Any) -> None:
    session = make_session(frozen=True)
    frame = random_frames(1, seed=6)
    stream = client.stream()  # no session: named per request
    expect_error(grpc.StatusCode.FAILED_PRECONDITION, stream.receive)
    ok = stream.step(frame, steps=0, session_id=session.id)
    assert ok.ok.all() and ok.request_id == 0
    error = expect_error(
        grpc.StatusCode.NOT_FOUND, stream.step, frame, steps=0, session_id="no-such-session"
    )
    assert error.request_id == 1
    error = expect_error(grpc.StatusCode.INVALID_ARGUMENT, stream.step, frame, steps=0)
    assert error.request_id == 2  # empty session id: the request fails, not the stream
    bad = stream.step([frame[0], b"\x89PNG\r\n\x1a\n..."], steps=0, session_id=session.id)
    assert bad.ok.tolist() == [True, False] and bad.request_id == 3
    expect_error(
        grpc.StatusCode.INVALID_ARGUMENT,
        stream.step,
        [frame[0], b"\x89PNG\r\n\x1a\n..."],
        steps=0,
        session_id=session.id,
        raise_on_item_error=True,
    )
    stream.send(frame, steps=1, session_id=session.id)
    expect_error(grpc.StatusCode.FAILED_PRECONDITION, stream.step, frame, steps=2)
    assert stream.outstanding == 1
    stream.close()  # drops the outstanding answer, ends OK
    assert stream.finished and stream.outstanding == 0
    stream.close()  # idempotent
    expect_error(grpc.StatusCode.FAILED_PRECONDITION, stream.send, frame, steps=3)


def test_stream_send_and_receive_on_two_threads(make_session: Any) -> None:
    session = make_session(frozen=True)
    frames = random_frames(40, seed=7)
    with session.stream(timeout=60) as stream:

        def sender() -> List[int]:
            return [stream.send(frames[i], steps=i, env_ids="t") for i in range(40)]

        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            sent = pool.submit(sender)
            received = [stream.receive(raise_on_item_error=True).request_id for _ in range(40)]
        assert sent.result() == list(range(40))
    assert received == list(range(40))
    assert session.refresh().info.counters.frames == 40


# ---- labelling ---------------------------------------------------------------------------------
def lease(session: ar3l.Session, n: int, **kwargs: Any) -> List[ar3l.LeasedQuery]:
    """Leases exactly n queries (the sampler writes them in the background)."""
    queries: List[ar3l.LeasedQuery] = []
    for _ in range(50):
        queries += session.lease_queries(n - len(queries), max_wait_ms=200, **kwargs)
        if len(queries) >= n:
            return queries
    raise AssertionError(f"only {len(queries)} of {n} queries could be leased")


def test_lease_ingest_and_fail(client: ar3l.RewardClient, make_session: Any) -> None:
    session = make_session(
        pairs_per_1000_steps=1000, replay_keep_fraction=1.0, updates_per_1000_steps=0
    )
    frames = random_frames(24, seed=8)
    truths = [float(i) for i in range(24)]
    session.compute_rewards(
        frames, steps=range(24), env_ids="a", episode_ids="e", ground_truth=truths
    )
    queries = lease(session, 4, lease_ms=60000, labeler_id="py-test")
    for q in queries:
        assert q.session_id == session.id and q.goal == session.config.goal
        assert q.first.encoding == ar3l.common_pb2.Image.PNG and q.first.data[:4] == b"\x89PNG"
        assert (q.first.width, q.first.height) == (48, 48) and q.attempts == 0
        assert q.ground_truth_first in truths and q.ground_truth_second in truths
        assert q.lease_deadline_unix_ms > 0
    assert len({q.id for q in queries}) == 4

    outcomes = client.ingest_labels(
        [
            ar3l.QueryLabel(queries[0].id, ar3l.SECOND_BETTER, source_backend="scripted"),
            ar3l.QueryLabel(queries[0].id, ar3l.FIRST_BETTER),  # second label of the same query
            ar3l.QueryLabel(queries[1].id, 2),
            ar3l.QueryLabel(queries[1].id, None),
            ar3l.QueryLabel(10**12, 1),
        ]
    )
    assert [o.outcome for o in outcomes] == ["ACCEPTED", "DUPLICATE"] + ["REJECTED"] * 3
    assert outcomes[0].label_id > 0 and outcomes[1].label_id == outcomes[0].label_id
    assert outcomes[2].label_id == 0 and "2" in outcomes[2].reason
    assert all(o.reason for o in outcomes[2:])
    assert [o.index for o in outcomes] == [0, 1, 2, 3, 4]

    failed = session.fail_queries(
        [
            (queries[1].id, "unparseable answer"),
            ar3l.QueryFailure(queries[0].id, "late"),
            (987654321, "?"),
        ],
        labeler_id="py-test",
    )
    assert failed[0].ok and failed[0].status == "PENDING" and failed[0].query_id == queries[1].id
    assert failed[1].error.code == grpc.StatusCode.FAILED_PRECONDITION  # already labelled
    assert failed[2].error.code == grpc.StatusCode.NOT_FOUND and failed[2].status is None
    failed_map = client.fail_queries({queries[2].id: "gave up"})
    assert failed_map[0].status == "PENDING"

    # The sampler writes its 24 queries in the background: lease the rest once it is done.
    deadline = time.monotonic() + 10
    while session.refresh().info.counters.queries_sampled < 24 and time.monotonic() < deadline:
        time.sleep(0.05)
    again = session.lease_queries(1000, lease_ms=60000)
    by_id = {q.id: q for q in again}
    assert queries[1].id in by_id and by_id[queries[1].id].attempts == 1
    assert queries[0].id not in by_id  # labelled: never leased again
    counters = session.refresh().info.counters  # `labels`: stored, counted at once
    assert counters.queries_labelled == 1 and counters.labels == 1

    expect_error(grpc.StatusCode.NOT_FOUND, client.lease_queries, "no-such-session")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, session.lease_queries, 1001)
    assert session.lease_queries(5) == []  # nothing pending: not an error


def test_label_counters_count_duplicates_and_rejections(make_session: Any) -> None:
    session = make_session(pairs_per_1000_steps=1000, replay_keep_fraction=1.0)
    session.compute_rewards(random_frames(8, seed=16), steps=range(8), env_ids="a")
    query = lease(session, 1)[0]
    outcomes = session.ingest_labels(
        [ar3l.QueryLabel(query.id, 1), ar3l.QueryLabel(query.id, 0), ar3l.QueryLabel(query.id, 7)]
    )
    assert [o.outcome for o in outcomes] == ["ACCEPTED", "DUPLICATE", "REJECTED"]
    assert outcomes[1].reason == ""  # the proto: a reason only for REJECTED
    assert outcomes[2].reason.startswith("labels[2]")
    counters = session.stats().counters
    assert (counters.labels_duplicate, counters.labels_rejected) == (1, 1)
    assert counters.labels == 1  # stored labels, counted as soon as they are acknowledged


def test_inline_pairs(client: ar3l.RewardClient, make_session: Any) -> None:
    session = make_session(pairs_per_1000_steps=0)
    a, b = random_frames(2, seed=9)
    outcomes = session.ingest_labels(
        [
            ar3l.PairLabel("", a, b, 1, ground_truth_first=0.0, ground_truth_second=1.0),
            ar3l.PairLabel(session.id, png_bytes(a), b, ar3l.UNSURE, source_backend="offline"),
            ar3l.PairLabel("no-such-session", a, b, 0),
            ar3l.PairLabel("", a, b, 5),
        ]
    )
    assert [o.outcome for o in outcomes] == ["ACCEPTED", "ACCEPTED", "REJECTED", "REJECTED"]
    assert outcomes[0].label_id != outcomes[1].label_id
    with pytest.raises(ar3l.AR3LError) as info:
        client.ingest_labels([ar3l.PairLabel(session.id, a, b, -7)], raise_on_rejected=True)
    assert info.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert len(info.value.item_errors) == 1
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, client.ingest_labels, ["not a label"])
    expect_error(
        grpc.StatusCode.INVALID_ARGUMENT,
        client.ingest_labels,
        [ar3l.PairLabel(session.id, a.astype(np.int16), b, 1)],
    )
    assert session.model_info().labels_total == 2


def test_tune_allocator_applies_on_glibc(make_session: Any) -> None:
    """The opt-in malloc tuning for high-rate trainers is applied here (glibc) and leaves the
    client working; it is idempotent."""
    assert ar3l.tune_allocator() is True
    assert ar3l.tune_allocator() is True
    session = make_session(pairs_per_1000_steps=0)
    batch = session.compute_rewards(random_frames(4, seed=3), steps=0, env_ids=list("abcd"))
    assert batch.ok.all() and len(batch.dual) == 4


def test_ingest_labels_splits_large_uploads(address: str, make_session: Any) -> None:
    """More labels than one call takes (by bytes and by count) go in several calls; outcomes,
    indices and reasons read as if it were one."""
    session = make_session(pairs_per_1000_steps=0, updates_per_1000_steps=0)
    frames = random_frames(2, seed=21, size=84)  # 2 x 21 KB raw per pair
    pairs = [ar3l.PairLabel(session.id, frames[0], frames[1], i % 2) for i in range(60)]
    pairs[45] = ar3l.PairLabel(session.id, frames[0], frames[1], 9)  # in a later call
    calls = []
    with ar3l.RewardClient(address, timeout=30.0, max_message_bytes=1 << 20) as small:
        original = small._stub.IngestLabels
        small._stub.IngestLabels = lambda request, **kw: (
            calls.append(len(request.labels)) or original(request, **kw)
        )
        outcomes = small.ingest_labels(pairs)
        assert len(calls) >= 5 and sum(calls) == 60  # ~2.6 MB in calls of <= 512 KiB
        assert [o.index for o in outcomes] == list(range(60))
        assert [o.outcome for o in outcomes].count("ACCEPTED") == 59
        assert outcomes[45].outcome == "REJECTED" and outcomes[45].reason.startswith("labels[45]")
        assert session.model_info().labels_total == 59
        calls.clear()
        unknown = small.ingest_labels([ar3l.QueryLabel(10**9 + i, 1) for i in range(1200)])
        assert calls == [1000, 200]
        assert all(o.outcome == "REJECTED" for o in unknown)
        assert unknown[1100].reason.startswith("labels[1100]"), unknown[1100].reason


# ---- models ------------------------------------------------------------------------------------
def test_train_export_import(client: ar3l.RewardClient, make_session: Any) -> None:
    session = make_session(pairs_per_1000_steps=0, updates_per_1000_steps=0, batch_size=8)
    expect_error(grpc.StatusCode.FAILED_PRECONDITION, session.train, 5)  # no labels yet
    frames = [dot_frame(p) for p in range(9)]
    pairs = [
        ar3l.PairLabel("", frames[i], frames[j], int(j > i))
        for i in range(9)
        for j in range(9)
        if i != j
    ]
    session.ingest_labels(pairs[:40], raise_on_rejected=True)
    info = session.model_info()
    assert info.model_version == 0 and info.labels_total == 40 and info.metrics.updates == 0
    assert not info.HasField("latest_checkpoint_version")
    assert info.architecture == (
        "backbone=cnn;embedding_dim=16;ensemble_size=1;head_hidden=16;"
        "input_height=48;input_width=48"
    )
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, session.train, 0)

    trained = session.train(20)
    assert trained.model_version == 1 and trained.metrics.updates == 20
    # The default audit set (10%) is held out of training and measures the version Train made.
    assert trained.metrics.audit_pairs > 0
    assert trained.metrics.labels_used + trained.metrics.audit_pairs == 40
    assert trained.metrics.absolute_loss > 0
    assert session.model_info().model_version == 1

    checkpoint = session.export_checkpoint()
    assert checkpoint.session_id == session.id and checkpoint.version == 1
    assert checkpoint.architecture == info.architecture and len(checkpoint.data) > 1000
    assert checkpoint.metrics.updates == 20

    target = make_session(frozen=True, seed=99)  # other initial weights
    before = target.compute_rewards(np.stack(frames), steps=0, env_ids=range(9))
    source = session.compute_rewards(np.stack(frames), steps=0, env_ids=range(9))
    imported = target.import_checkpoint(checkpoint)
    assert imported.model_version == 2  # above both the target's 0 and the checkpoint's 1
    assert imported.metrics.updates == 20
    after = target.compute_rewards(np.stack(frames), steps=0, env_ids=[f"x{i}" for i in range(9)])
    np.testing.assert_allclose(after.absolute, source.absolute, atol=1e-5)
    assert not np.allclose(before.absolute, source.absolute, atol=1e-3)
    assert np.all(after.model_version == 2)

    # Frozen sessions do not train; a stored version exports, an unknown one does not.
    expect_error(grpc.StatusCode.FAILED_PRECONDITION, target.train, 5)
    stored = target.model_info().latest_checkpoint_version
    assert target.export_checkpoint(stored).version == stored
    expect_error(grpc.StatusCode.NOT_FOUND, target.export_checkpoint, 12345)

    other = make_session(frozen=True, embedding_dim=32)
    error = expect_error(grpc.StatusCode.INVALID_ARGUMENT, other.import_checkpoint, checkpoint.data)
    assert "embedding_dim" in error.message
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, other.import_checkpoint, b"not a checkpoint")
    expect_error(grpc.StatusCode.NOT_FOUND, client.import_checkpoint, "no-such-session", checkpoint)
    expect_error(grpc.StatusCode.NOT_FOUND, client.model_info, "no-such-session")
    expect_error(grpc.StatusCode.NOT_FOUND, client.train, "no-such-session", 1)


def test_stats(client: ar3l.RewardClient, make_session: Any) -> None:
    session = make_session(replay_keep_fraction=1.0, pairs_per_1000_steps=0)
    session.compute_rewards(random_frames(6, seed=10), steps=range(6), env_ids="a", env_rewards=1.5)
    session.compute_rewards(
        random_frames(2, seed=11), steps=0, env_ids=["b", "c"], episode_ids=["x", "y"]
    )
    stats = session.stats()
    assert stats.session_id == session.id and stats.sessions == 1
    assert stats.counters.frames == 8 and stats.counters.env_steps == 8
    assert stats.counters.env_reward_frames == 6
    assert stats.counters.env_reward_sum == pytest.approx(9.0)
    assert stats.replay.episodes == 3 and stats.replay.frames == 8 and stats.replay.bytes > 0
    assert stats.server_version and stats.server_start_unix_ms > 0
    total = client.stats()
    assert total.session_id == "" and total.sessions >= 1
    assert total.counters.frames >= 8
    expect_error(grpc.StatusCode.NOT_FOUND, client.stats, "no-such-session")


# ---- auth, TLS, metadata -----------------------------------------------------------------------
def test_bearer_token(auth_server: ServerProcess) -> None:
    frame = random_frames(1, seed=12)
    with ar3l.RewardClient(auth_server.address) as anonymous:
        assert anonymous.health_check() == "SERVING"  # health needs no token
        expect_error(grpc.StatusCode.UNAUTHENTICATED, anonymous.list_sessions)
        stream = anonymous.stream("x")
        stream.send(frame, steps=0)
        expect_error(grpc.StatusCode.UNAUTHENTICATED, stream.receive)
        assert stream.finished
    with ar3l.RewardClient(auth_server.address, token="wrong") as wrong:
        expect_error(grpc.StatusCode.UNAUTHENTICATED, wrong.create_session, "goal")
        expect_error(grpc.StatusCode.UNAUTHENTICATED, wrong.stats)
    with ar3l.RewardClient(auth_server.address, token=AUTH_TOKEN) as good:
        session = good.create_session("goal", **SMALL_MODELS, frozen=True)
        assert session.compute_rewards(frame, steps=0).ok.all()
        with session.stream() as stream:
            assert stream.step(frame, steps=1).ok.all()
        assert good.get_session(session.id).info.counters.frames == 2


@pytest.fixture(scope="module")
def certificates(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_test_certificates(tmp_path_factory.mktemp("tls"))


def test_tls(tmp_path: Path, certificates: Path) -> None:
    args = [
        "--tls-cert", str(certificates / "server.pem"),
        "--tls-key", str(certificates / "server.key"),
    ]  # fmt: skip
    with running_server(tmp_path / "tls-server", args) as server:
        with ar3l.RewardClient(server.address, root_certificates=certificates / "ca.pem") as tls:
            assert tls.health_check() == "SERVING"
            session = tls.create_session("goal", **SMALL_MODELS, frozen=True)
            assert session.compute_rewards(random_frames(1, seed=13), steps=0).ok.all()
        pem = (certificates / "ca.pem").read_bytes()
        with ar3l.RewardClient(server.address, root_certificates=pem, timeout=5) as tls_bytes:
            assert tls_bytes.get_session(session.id).id == session.id
        with ar3l.RewardClient(server.address, timeout=5) as plaintext:
            expect_error(grpc.StatusCode.UNAVAILABLE, plaintext.list_sessions)
        with ar3l.RewardClient(server.address, tls=True, timeout=5) as system_roots:
            expect_error(grpc.StatusCode.UNAVAILABLE, system_roots.list_sessions)


class _RecordingServicer(reward_service_pb2_grpc.RewardServiceServicer):
    """An in-process RewardService that records the metadata of every call."""

    def __init__(self) -> None:
        self.calls: List[Tuple[str, Dict[str, str]]] = []
        self.lock = threading.Lock()

    def _record(self, name: str, context: grpc.ServicerContext) -> None:
        with self.lock:
            self.calls.append((name, {k: v for k, v in context.invocation_metadata()}))

    def GetSession(self, request: Any, context: grpc.ServicerContext) -> Any:
        self._record("GetSession", context)
        return reward_service_pb2.Session(id=request.session_id)

    def ComputeRewards(self, request: Any, context: grpc.ServicerContext) -> Any:
        self._record("ComputeRewards", context)
        return reward_service_pb2.ComputeRewardsResponse(
            items=[reward_service_pb2.ComputeRewardsResponse.Item() for _ in request.observations],
            request_id=request.request_id,
        )

    def StreamRewards(self, requests: Any, context: grpc.ServicerContext) -> Any:
        self._record("StreamRewards", context)
        for request in requests:
            yield reward_service_pb2.ComputeRewardsResponse(request_id=request.request_id + 1000)

    def GetStats(self, request: Any, context: grpc.ServicerContext) -> Any:
        self._record("GetStats", context)
        return reward_service_pb2.Stats()


def test_metadata_and_order_check_on_the_wire() -> None:
    """Token and ar3l-session-id metadata as a server receives them; a stream answering with
    the wrong request_id is reported, not silently accepted."""
    servicer = _RecordingServicer()
    fake = grpc.server(concurrent.futures.ThreadPoolExecutor(4))
    reward_service_pb2_grpc.add_RewardServiceServicer_to_server(servicer, fake)
    port = fake.add_insecure_port("127.0.0.1:0")
    fake.start()
    try:
        with ar3l.RewardClient(f"127.0.0.1:{port}", token="tok", metadata=[("X-Trace", "7")]) as c:
            c.get_session("sess-1")
            batch = c.compute_rewards("sess-1", random_frames(2, seed=14), steps=0)
            c.stats()
            stream = c.stream("sess-1")
            frame = random_frames(1, seed=15)
            error = expect_error(grpc.StatusCode.INTERNAL, stream.step, frame, steps=0)
            assert "out of request order" in error.message
            stream.cancel()
    finally:
        fake.stop(None)
    # Items with neither reward nor error are reported as INTERNAL item errors.
    assert [e.code for e in batch.failed] == [grpc.StatusCode.INTERNAL] * 2
    names = [name for name, _ in servicer.calls]
    assert names == ["GetSession", "ComputeRewards", "GetStats", "StreamRewards"]
    for name, metadata in servicer.calls:
        assert metadata.get("authorization") == "Bearer tok", name
        assert metadata.get("x-trace") == "7", name
        expected = None if name == "GetStats" else "sess-1"
        assert metadata.get("ar3l-session-id") == expected, name


# ---- errors and options ------------------------------------------------------------------------
def test_error_values() -> None:
    error = ar3l.AR3LError(
        grpc.StatusCode.NOT_FOUND,
        "gone",
        request_id=3,
        item_errors=[ar3l.ItemError(grpc.StatusCode.INVALID_ARGUMENT, "bad", 1)],
    )
    copy = pickle.loads(pickle.dumps(error))
    assert (copy.code, copy.message, copy.request_id, copy.item_errors) == (
        error.code,
        error.message,
        error.request_id,
        error.item_errors,
    )
    assert str(error) == "NOT_FOUND: gone"
    assert ar3l.status_code(16) == grpc.StatusCode.UNAUTHENTICATED
    assert ar3l.status_code(999) == grpc.StatusCode.UNKNOWN


def test_client_option_errors(tmp_path: Path) -> None:
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, ar3l.RewardClient, "")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, ar3l.RewardClient, "h:1", token="a\nb")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, ar3l.RewardClient, "h:1", private_key=b"k")
    expect_error(grpc.StatusCode.INVALID_ARGUMENT, ar3l.RewardClient, "h:1", max_message_bytes=0)
    error = expect_error(
        grpc.StatusCode.INVALID_ARGUMENT,
        ar3l.RewardClient,
        "h:1",
        root_certificates=tmp_path / "missing.pem",
    )
    assert "missing.pem" in error.message
    with ar3l.RewardClient("127.0.0.1:1", timeout=2) as unreachable:
        expect_error(grpc.StatusCode.UNAVAILABLE, unreachable.list_sessions)
        expect_error(grpc.StatusCode.UNAVAILABLE, unreachable.wait_ready, 0.2)


def _list_services_via_reflection(address: str, token: str = "") -> bytes:
    """A whole ServerReflectionInfo call asking once for the service list (raw protobuf
    bytes: field 7 `list_services` = ""); the answers joined."""
    metadata = (("authorization", "Bearer " + token),) if token else ()
    with grpc.insecure_channel(address) as channel:
        call = channel.stream_stream(
            "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
            request_serializer=lambda raw: raw,
            response_deserializer=lambda raw: raw,
        )
        return b"".join(call(iter([b"\x3a\x00"]), timeout=10, metadata=metadata))


def test_reflection_is_behind_the_token(server: ServerProcess, auth_server: ServerProcess) -> None:
    # No token configured: reflection describes the API (the answer names our service).
    assert b"ar3l.v1.RewardService" in _list_services_via_reflection(server.address)
    # A token configured: an anonymous caller learns nothing and gets UNAUTHENTICATED.
    with pytest.raises(grpc.RpcError) as error:
        _list_services_via_reflection(auth_server.address)
    assert error.value.code() == grpc.StatusCode.UNAUTHENTICATED
    assert b"ar3l.v1.RewardService" in _list_services_via_reflection(
        auth_server.address, token=AUTH_TOKEN
    )


def test_release_gives_queries_back_without_an_attempt(make_session: Any) -> None:
    session = make_session(pairs_per_1000_steps=1000, replay_keep_fraction=1.0)
    session.compute_rewards(random_frames(8, seed=21), steps=range(8), env_ids="r")
    first, second = lease(session, 2)[:2]
    outcomes = session.fail_queries([(first.id, "stopping")], release=True)
    assert outcomes[0].status == "PENDING"
    session.fail_queries([(second.id, "unparseable answer")])
    attempts = {q.id: q.attempts for q in session.lease_queries(100, lease_ms=60000)}
    assert attempts[first.id] == 0  # released: not an attempt
    assert attempts[second.id] == 1  # failed: one attempt
