"""`make cartpole` at small scale, and the parts it is built from: the task as the paper and
RL-VLM-F define it, frames like the paper's labelled CartPole images, model-size replay frames
that the relabel call rewards as the live call rewarded the full frames, and one short run in
which a SAC agent trained only on AR3L rewards (real ``ar3l-reward-server`` and
``ar3l-labeler`` processes, scripted teacher) beats a random policy on the ground truth.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
BUILD = Path(os.environ.get("AR3L_BUILD_DIR", str(REPO / "build"))).resolve()
sys.path.insert(0, str(REPO / "examples" / "cartpole"))

import cartpole_env  # noqa: E402
import run_cartpole  # noqa: E402
from cartpole_env import (  # noqa: E402
    HORIZON,
    THETA_STOP,
    X_STOP,
    CartPoleEnv,
    downsample,
    render,
)

DATASET = REPO.parent / "shared" / "datasets" / "vlm-pairs" / "CartPole-v1"


def test_cartpole_env_is_the_papers_task() -> None:
    env = CartPoleEnv()
    obs, info = env.reset(seed=5)
    assert obs.shape == (4,) and obs.dtype == np.float32
    assert np.all(np.abs(obs) <= 0.05)  # starts upright
    assert info["ground_truth"] == pytest.approx(-abs(math.degrees(obs[2])))
    # Pushing right all the time: the pole falls left to its stop and stays there; the cart
    # stops at the end of the track; the episode still lasts exactly HORIZON steps.
    for t in range(1, HORIZON + 1):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0], np.float32))
        assert not terminated
        assert truncated == (t == HORIZON)
        assert abs(obs[2]) <= THETA_STOP + 1e-6 and abs(obs[0]) <= X_STOP + 1e-6
        assert reward == pytest.approx(-abs(math.degrees(obs[2])), abs=1e-4)
    assert obs[2] == pytest.approx(-THETA_STOP)  # the pole rests on its stop
    assert obs[3] == 0.0  # no velocity into the stop
    assert info["success"] is False
    # An action out of range is clipped to the range (force 10 N at most).
    a, b = CartPoleEnv(), CartPoleEnv()
    a.reset(seed=1), b.reset(seed=1)
    assert np.array_equal(a.step([7.0])[0], b.step([1.0])[0])
    # Doing nothing from upright keeps the pole within 5 degrees only for a while: the task
    # needs control (the unstable equilibrium), and success is judged at the last step.
    env.reset(seed=2)
    env.state = np.array([0.0, 0.0, 0.0, 0.0])
    for _ in range(HORIZON):
        obs, *_, info = env.step([0.0])
    assert info["success"] is True and obs[2] == 0.0
    env.state = np.array([0.0, 0.0, 0.01, 0.0])
    env.t = 0
    for _ in range(HORIZON):
        obs, *_, info = env.step([0.0])
    assert info["success"] is False


def test_frames_have_the_papers_layout() -> None:
    frame = render(0.0)
    assert frame.shape == (200, 200, 3) and frame.dtype == np.uint8
    colours = {tuple(c) for c in frame.reshape(-1, 3)}
    assert {(255, 255, 255), (0, 0, 0), (202, 152, 101), (129, 132, 203)} <= colours
    black = np.argwhere(np.all(frame == 0, axis=-1))
    cart = black[black[:, 0] != cartpole_env._TRACK_ROW]
    assert (cart[:, 0].min(), cart[:, 0].max()) == (144, 174)  # 31 px high
    assert (cart[:, 1].min(), cart[:, 1].max()) == (75, 125)  # 51 px wide, centred
    pole = np.argwhere(np.all(frame == (202, 152, 101), axis=-1))
    assert 95 <= pole[:, 1].min() and pole[:, 1].max() <= 104  # upright: 10 px wide
    assert 30 <= pole[:, 0].min() <= 34  # 120 px above the axle
    # Leaning right (theta > 0, as in Gym) moves the pole's top to the right.
    tilted = np.argwhere(np.all(render(0.3) == (202, 152, 101), axis=-1))
    top = tilted[tilted[:, 0] == tilted[:, 0].min()]
    assert top[:, 1].mean() > 130
    small = downsample(frame, 50)
    assert small.shape == (50, 50, 3)
    assert np.array_equal(small[0, 0], [255, 255, 255])


def test_frames_match_the_datasets_cartpole_images() -> None:
    if not DATASET.is_dir():
        pytest.skip(f"the paper's CartPole frames are not here ({DATASET}): see ../shared/datasets")
    from PIL import Image

    theirs = np.array(Image.open(DATASET / "0" / "00.png").convert("RGB"))
    ours = render(0.0)
    assert theirs.shape == ours.shape
    # Same track row, cart box and axle; the pole's colour, width and length.
    for image in (theirs, ours):
        assert np.all(image[159] == 0)  # the track
        black = np.argwhere(np.all(image == 0, axis=-1))
        assert (black[:, 0].min(), black[:, 0].max()) == (144, 174)
        assert (black[black[:, 0] == 170][:, 1].min(), black[:, 1][black[:, 0] == 170].max()) == (75, 125)
        axle = np.argwhere(np.all(image == (129, 132, 203), axis=-1))
        assert np.abs(axle.mean(axis=0) - (152, 100)).max() <= 0.5
        pole = np.argwhere(np.all(image == (202, 152, 101), axis=-1))
        assert abs(pole[:, 0].min() - 32) <= 1 and abs(pole[:, 0].max() - 157) <= 1
    their_black = np.argwhere(np.all(theirs == 0, axis=-1))
    our_black = np.argwhere(np.all(ours == 0, axis=-1))
    assert abs(len(their_black) - len(our_black)) <= 0.05 * len(their_black)
    assert their_black[:, 0].min() == our_black[:, 0].min()  # the cart's top edge
    their_pole = np.sum(np.all(theirs == (202, 152, 101), axis=-1))
    our_pole = np.sum(np.all(ours == (202, 152, 101), axis=-1))
    assert abs(their_pole - our_pole) <= 0.15 * their_pole  # pygame fills edges inclusively
    assert np.sum(np.all(theirs == (129, 132, 203), axis=-1)) > 50
    assert np.sum(np.all(ours == (129, 132, 203), axis=-1)) > 50


def test_model_size_copies_relabel_to_the_live_rewards(make_session) -> None:
    """The CartPole learner keeps 50 x 50 copies (an exact 4 x 4 area average) and relabels
    them; the live rewards came from the 200 x 200 frames, resized by the server. At the same
    model version both must give the same rewards (up to the last bit of the resize)."""
    session = make_session(frozen=True, ensemble_size=3, seed=4, input_width=50,
                           input_height=50, k=16, tau=0.52)  # fmt: skip
    rng = np.random.default_rng(3)
    thetas = np.cumsum(rng.normal(0, 0.05, 60))
    full = np.stack([render(t) for t in thetas])
    live = session.compute_rewards(full, steps=range(60), env_ids="e", episode_ids="ep")
    small = np.stack([downsample(f, 50) for f in full])
    again = session.relabel(small, "e", "ep", range(60))
    assert again.model_version == int(live.model_version[0])
    assert np.max(np.abs(again.absolute - live.absolute)) < 1e-3
    assert np.max(np.abs(again.dual - live.dual)) < 1e-3
    agree = np.mean(again.relative == live.relative)
    assert agree >= 0.95, (agree, again.relative_p_forward - live.relative_p_forward)


def test_a_short_run_learns_from_ar3l_rewards_and_beats_random(tmp_path: Path) -> None:
    """One seed of the relative variant, shortened: the SAC agent's reward is only the
    service's (checked on every step), its evaluation is on the ground truth, and it must beat
    the random policy's ground-truth return by a clear margin."""
    config = run_cartpole.CartPoleConfig(
        seeds=[1], variants=["relative", "random"], env_steps=7_000, eval_every=1_000
    )
    lines = []

    def log(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    results = run_cartpole.run_experiment(
        config, BUILD, out_dir=tmp_path, progress_every_s=20.0, log=log
    )
    report = "\n".join(lines) + "\n" + run_cartpole.table(results, config)
    learned, random = results["relative"], results["random"]
    # Ground-truth return: the sum of -|theta| in degrees over 100 steps (0 is perfect; the
    # pole lying on its 30-degree stop for the whole episode is -3000).
    assert learned["return_final_per_seed"][0] > random["return_final_per_seed"][0] + 1000, report
    assert learned["return_final_per_seed"][0] > -600, report
    assert learned["agent_reward_mismatches"] == 0, report
    assert learned["labels_used"] >= 150, report
    assert learned["relabels_per_seed"][0] >= 5, report
    log_ = learned["relabel_log_per_seed"][0]
    assert all(x["failed"] == 0 for x in log_), log_
    assert 0.8 <= results["teacher_accuracy"] <= 0.97, results["teacher"]
    saved = json.loads((tmp_path / "cartpole.json").read_text())
    for key in ("success_rate", "success_rate_final", "per_seed", "labels_used", "env_steps"):
        assert key in saved["relative"] and key in saved["random"]
    assert "wall_s" in saved and "teacher_accuracy" in saved
    assert (tmp_path / "cartpole.png").stat().st_size > 10_000
