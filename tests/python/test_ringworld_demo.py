"""`make demo` at small scale: RingWorld RL against real ``ar3l-reward-server`` and
``ar3l-labeler`` processes (scripted teacher), one seed, absolute-only, relative-only and
dual_potential (alpha 0.5 with the potential-shaped absolute term).

The relative-only and the dual_potential agents must learn to move clockwise and the
absolute-only one must not (the paper's Figure 2; potential shaping leaves the relative
reward's optimal policies unchanged, so the absolute model's top state is no attractor). The
env's own reward is made to reward *counter-clockwise* moves here, so an agent that learned
from it instead of the service's reward would go the wrong way; the agent's reward must also
equal the service's reward on every step, and the dual_potential rewards the formula
``alpha * (gamma * absolute(x_t) - absolute(x_prev)) / 2 + (1 - alpha) * relative``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
BUILD = Path(os.environ.get("AR3L_BUILD_DIR", str(REPO / "build"))).resolve()
sys.path.insert(0, str(REPO / "examples" / "ringworld"))

import run_demo  # noqa: E402
from ringworld_env import (  # noqa: E402
    POSITIONS,
    RingWorldEnv,
    VecRingWorld,
    frame_of,
    move_of,
)

#: Env steps per run: the relative model orders the ring after ~250-450 updates (5-9k steps
#: at 50 per 1000; seed 2 in the demo: 5-6k), and the agent needs a few hundred steps more.
#: 10k was too few once in CI (commit 621a48c): dual_potential's session had not ordered the
#: ring by then (cw/stay/ccw +0.10/-0.01/+0.02 at 10k, progress 0.02) while relative's had by
#: 5.4k; its online training runs beside the agents, so when it gets there varies run to run.
STEPS = 14_000
SEED = 2
VARIANTS = ["absolute", "relative", "dual_potential"]


class AntiRewardRingWorld(RingWorldEnv):
    """RingWorld whose own reward pays counter-clockwise moves (the demo only logs it)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, -reward, terminated, truncated, info


def test_ringworld_env_follows_the_spec() -> None:
    env = RingWorldEnv()
    obs, info = env.reset(seed=3, options={"start": 11})
    assert obs.tolist() == [11] and info["position"] == 11
    assert [move_of(a) for a in (1.0, 0.34, 0.33, 0.0, -0.33, -0.34, -1.0)] == [1, 1, 0, 0, 0, -1, -1]
    obs, reward, terminated, truncated, info = env.step([1.0])
    assert (obs.tolist(), reward, terminated, truncated, info["position"]) == ([0], 1.0, False, False, 0)
    obs, reward, *_ = env.step([-0.9])
    assert (obs.tolist(), reward) == ([11], -1.0)
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype.name == "uint8"
    frames = {bytes(frame_of(p)) for p in range(POSITIONS)}
    assert len(frames) == POSITIONS  # 12 distinct renders
    for t in range(3, 201):
        *_, terminated, truncated, _ = env.step([0.0])
        assert not terminated and truncated == (t == 200)
    venv = VecRingWorld([lambda: RingWorldEnv() for _ in range(2)], seed=5)
    venv.reset()
    for _ in range(199):
        venv.step([[1.0], [0.0]])
    _, rewards, dones, infos = venv.step([[1.0], [0.0]])
    assert dones.tolist() == [True, True] and "terminal_observation" in infos[0]
    assert rewards.tolist() == [1.0, 0.0]


def test_shaping_check_follows_the_formula() -> None:
    """The demo's check of the dual_potential rewards (no server): a reward computed by the
    formula passes, one off by 1e-3 is a mismatch, and x_prev restarts at each reset frame."""
    run = run_demo.Run("dual_potential", 1, 0.5, "ABSOLUTE_TERM_POTENTIAL", 0.95)
    check = run_demo.ShapingCheck(run)
    g = float(np.float32(0.95))

    def info(absolute: float, relative: float, dual: float, version: int = 3) -> dict:
        return {"ar3l_absolute": absolute, "ar3l_relative": relative, "ar3l_dual": dual,
                "ar3l_model_version": version}  # fmt: skip

    check.episode_starts([info(0.4, 0.0, 0.0), info(-0.2, 0.0, 0.0)], range(2))
    check.steps([
        info(0.6, 1.0, 0.5 * (g * 0.6 - 0.4) / 2 + 0.5),
        info(-0.2, 0.0, 0.5 * (g * -0.2 + 0.2) / 2 + 1e-3),  # off: a mismatch
    ])  # fmt: skip
    check.episode_starts([None, info(0.9, 0.0, 0.0)], [1])  # env 1 starts a new episode
    check.steps([
        info(0.1, -1.0, 0.5 * (g * 0.1 - 0.6) / 2 - 0.5),
        info(0.3, 1.0, 0.5 * (g * 0.3 - 0.9) / 2 + 0.5, version=4),  # new model: apart
    ])  # fmt: skip
    summary = check.summary()
    assert summary["steps_checked"] == 3 and summary["mismatches"] == 1, summary
    assert summary["steps_with_a_new_model_version"] == 1, summary
    assert summary["max_error_on_those"] < 1e-6, summary
    assert summary["first_frames"] == 3 and summary["first_frames_with_nonzero_dual"] == 0
    assert set(run_demo.VARIANTS) == {"absolute", "relative", "dual", "dual_potential"}
    assert [v.potential for v in run_demo.VARIANTS.values()] == [False, False, False, True]


def test_relative_and_dual_potential_learn_clockwise_and_absolute_does_not(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(run_demo, "RingWorldEnv", AntiRewardRingWorld)
    seed = int(os.environ.get("AR3L_DEMO_TEST_SEED", SEED))  # for stability runs
    config = run_demo.DemoConfig(
        seeds=[seed], variants=VARIANTS, env_steps=STEPS, eval_every=1_500
    )
    lines = []

    def log(line: str) -> None:  # shown by pytest when the test fails
        print(line, flush=True)
        lines.append(line)

    results = run_demo.run_experiment(
        config, BUILD, out_dir=tmp_path, progress_every_s=10.0, log=log
    )
    relative = results["relative"]["clockwise_progress_per_step"]
    absolute = results["absolute"]["clockwise_progress_per_step"]
    potential = results["dual_potential"]["clockwise_progress_per_step"]
    report = "\n".join(lines) + "\n" + run_demo.table(results, config)
    assert relative > 0.8, report
    assert absolute < 0.3, report
    assert relative - absolute > 0.6, report
    assert potential > 0.8, report

    # The dual_potential rewards are the formula's, on every step and in the probe.
    shaped = results["dual_potential"]
    assert shaped["absolute_term"] == "ABSOLUTE_TERM_POTENTIAL"
    assert shaped["potential_gamma"] == config.gamma
    for check in shaped["shaping_check_per_seed"]:
        assert check["steps_checked"] > STEPS // 2 and check["mismatches"] == 0, check
        assert check["first_frames"] > 0 and check["first_frames_with_nonzero_dual"] == 0, check
    for probe in shaped["reward_model_per_seed"]:
        assert probe["dual_formula_max_error"] < 1e-4, probe
        assert probe["first_frames_max_abs_dual"] == 0.0, probe
    assert "absolute_term" not in results["relative"]  # the LEVEL variants' JSON as before

    for variant in VARIANTS:
        r = results[variant]
        assert r["per_seed"] == [r["clockwise_progress_per_step"]]
        assert r["labels_used"] > 100 and r["vlm_queries"] >= r["labels_used"], r
        assert min(r["train_updates_per_seed"]) >= 0.05 * STEPS - 100, r  # schedule kept
        for check in r["agent_reward_check"]:
            # Every reward the agent learned from was the service's reward of that step.
            assert check["mismatches"] == 0, check
            assert check["rewards"] == STEPS, check
    # The env paid counter-clockwise moves: the clockwise agent's logged return is negative.
    assert results["relative"]["train_ground_truth_return_last_10_episodes"][0] < 0

    saved = json.loads((tmp_path / "ringworld.json").read_text())
    assert set(saved) >= {*VARIANTS, "config"}
    assert saved["relative"]["per_seed"] == results["relative"]["per_seed"]
    assert saved["dual_potential"]["per_seed"] == results["dual_potential"]["per_seed"]
    assert saved["dual_potential"]["potential_gamma"] == config.gamma
    assert (tmp_path / "ringworld.png").stat().st_size > 10_000
