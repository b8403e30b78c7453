"""Tests for dqn_core.envs.atari, run against the real Arcade Learning Environment."""

from __future__ import annotations

from typing import Any

import ale_py
import cv2
import gymnasium as gym
import numpy as np
import pytest

import dqn_core.envs.atari
from dqn_core.envs.atari import (
    ClipRewardEnv,
    EpisodicLifeEnv,
    FireResetEnv,
    FrameStack,
    MaxAndSkipEnv,
    NoopResetEnv,
    WarpFrame,
    list_atari_env_ids,
    make_atari_env,
)
from dqn_core.envs.common import EpisodeStats

gym.register_envs(ale_py)


class Recorder(gym.Wrapper):
    """Records every action, frame and reward that passes through it.

    ``resets`` counts resets; the other lists restart at every reset.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.resets = 0
        self.actions: list[int] = []
        self.frames: list[np.ndarray] = []
        self.rewards: list[float] = []

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.resets += 1
        self.actions, self.frames, self.rewards = [], [obs.copy()], []
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.actions.append(int(action))
        self.frames.append(obs.copy())
        self.rewards.append(float(reward))
        return obs, reward, terminated, truncated, info


class TerminateAfter(gym.Wrapper):
    """Forces terminated=True on the n-th step after reset (the emulator stays real)."""

    def __init__(self, env: gym.Env, n: int) -> None:
        super().__init__(env)
        self.n = n
        self.steps = 0

    def reset(self, **kwargs: Any):
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, reward, terminated or self.steps == self.n, truncated, info


def wrapper_chain(env: gym.Env) -> list[type]:
    """Wrapper types from outermost to innermost, ending with the raw env type."""
    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(type(env))
        env = env.env
    return [*chain, type(env)]


def find_wrapper(env: gym.Env, kind: type) -> gym.Wrapper:
    while not isinstance(env, kind):
        env = env.env
    return env


def raw(env_id: str) -> gym.Env:
    return gym.make(env_id)


# --- NoopResetEnv ----------------------------------------------------------------


def test_noop_count_in_range_seeded_and_varied():
    recorder = Recorder(raw("PongNoFrameskip-v4"))
    env = NoopResetEnv(recorder, noop_max=30)
    counts = []
    for seed in range(12):
        env.reset(seed=seed)
        assert 1 <= env.last_noops <= 30
        assert recorder.actions == [0] * env.last_noops  # exactly that many NOOPs
        counts.append(env.last_noops)
    assert len(set(counts)) > 1
    env.reset(seed=3)
    assert env.last_noops == counts[3]  # seeded by reset(seed=...)


def test_noop_bounds_are_inclusive():
    recorder = Recorder(raw("PongNoFrameskip-v4"))
    env = NoopResetEnv(recorder, noop_max=2)
    env.reset(seed=0)
    counts = set()
    for _ in range(20):
        env.reset()
        assert recorder.actions == [0] * env.last_noops
        counts.add(env.last_noops)
    assert counts == {1, 2}


# --- MaxAndSkipEnv ---------------------------------------------------------------


class ReferenceMaxAndSkip(gym.Wrapper):
    """The naive version of MaxAndSkipEnv: the env's own step, one frame at a time, every frame kept."""

    def __init__(self, env: gym.Env, skip: int = 4) -> None:
        super().__init__(env)
        self.skip = skip

    def step(self, action):
        frames, total = [], 0.0
        for _ in range(self.skip):
            obs, reward, terminated, truncated, info = self.env.step(action)
            frames.append(obs)
            total += float(reward)
            if terminated or truncated:
                break
        obs = np.maximum(frames[-2], frames[-1]) if len(frames) == self.skip >= 2 else frames[-1]
        return obs, total, terminated, truncated, info


def lockstep(ours: gym.Env, reference: gym.Env, steps: int, seed: int) -> dict[str, int]:
    """Plays the same random actions on both; asserts every step's outputs are identical."""
    rng = np.random.default_rng(seed)
    seen = {"rewards": 0, "terminated": 0, "truncated": 0}
    out_a, out_b = ours.reset(seed=seed), reference.reset(seed=seed)
    for _ in range(steps):
        for a, b in zip(out_a, out_b, strict=True):
            if isinstance(a, np.ndarray):
                assert a.dtype == b.dtype and np.array_equal(a, b)
            else:
                assert a == b and type(a) is type(b)
        if len(out_a) == 5 and (out_a[2] or out_a[3]):
            seen["terminated" if out_a[2] else "truncated"] += 1
            out_a, out_b = ours.reset(), reference.reset()
            continue
        action = int(rng.integers(ours.action_space.n))
        out_a, out_b = ours.step(action), reference.step(action)
        seen["rewards"] += out_a[1] != 0
    return seen


@pytest.mark.slow
@pytest.mark.parametrize("frame_limit", [108_000, 401, 402, 403, 404])
def test_max_and_skip_matches_the_naive_frame_by_frame_version(frame_limit):
    # Small frame limits truncate the game at each position inside a 4-frame step.
    def make(wrapper):
        return wrapper(gym.make("BreakoutNoFrameskip-v4", max_num_frames_per_episode=frame_limit), skip=4)

    seen = lockstep(make(MaxAndSkipEnv), make(ReferenceMaxAndSkip), 700, seed=frame_limit)
    assert seen["rewards"] > 0
    if frame_limit == 108_000:
        assert seen["terminated"] >= 1  # random Breakout loses all 5 lives in ~200 steps
    else:
        assert seen["truncated"] >= 5


def test_max_and_skip_on_grayscale_frames():
    def make(wrapper):
        return wrapper(gym.make("PongNoFrameskip-v4", obs_type="grayscale"), skip=4)

    ours = make(MaxAndSkipEnv)
    assert ours.reset(seed=0)[0].shape == (210, 160)
    assert lockstep(ours, make(ReferenceMaxAndSkip), 300, seed=0)["rewards"] > 0


def test_max_and_skip_returns_max_of_last_two_frames():
    env = MaxAndSkipEnv(raw("PongNoFrameskip-v4"), skip=4)
    twin = raw("PongNoFrameskip-v4")
    env.reset(seed=0)
    twin.reset(seed=0)
    for action in [2, 3, 2, 2, 1, 3]:
        obs, *_ = env.step(action)
        frames = [twin.step(action)[0] for _ in range(4)]
        assert obs.shape == (210, 160, 3) and obs.dtype == np.uint8
        assert np.array_equal(obs, np.maximum(frames[2], frames[3]))


@pytest.mark.parametrize("frame_limit", [5, 7])
def test_max_and_skip_stops_where_the_game_ends(frame_limit):
    env = MaxAndSkipEnv(gym.make("BreakoutNoFrameskip-v4", max_num_frames_per_episode=frame_limit))
    twin = raw("BreakoutNoFrameskip-v4")
    env.reset(seed=0)
    twin.reset(seed=0)
    env.step(1)
    obs, _, terminated, truncated, info = env.step(1)
    assert truncated and not terminated
    assert info["episode_frame_number"] == frame_limit
    frames = [twin.step(1)[0] for _ in range(frame_limit)]
    assert np.array_equal(obs, frames[-1])  # the frame the game ended on, alone


def test_max_and_skip_refuses_envs_it_cannot_skip_frames_of():
    with pytest.raises(TypeError, match="frameskip=1"):
        MaxAndSkipEnv(raw("ALE/Pong-v5"))
    with pytest.raises(TypeError, match="ale_py Atari env"):
        MaxAndSkipEnv(gym.make("CartPole-v1"))
    with pytest.raises(TypeError, match="rgb or grayscale frames"):
        MaxAndSkipEnv(gym.make("PongNoFrameskip-v4", obs_type="ram"))


def test_max_and_skip_calls_the_emulator_only_where_nothing_would_be_bypassed():
    assert MaxAndSkipEnv(raw("PongNoFrameskip-v4")).direct
    assert MaxAndSkipEnv(NoopResetEnv(raw("PongNoFrameskip-v4"))).direct  # reset-only wrappers are fine
    recorder = Recorder(raw("PongNoFrameskip-v4"))
    env = MaxAndSkipEnv(recorder)  # a wrapper that steps: the public path, so it sees every frame
    assert not env.direct
    env.reset(seed=0)
    for action in (2, 3, 0):
        env.step(action)
    assert recorder.actions == [2] * 4 + [3] * 4 + [0] * 4


@pytest.mark.slow
@pytest.mark.parametrize("frame_limit", [108_000, 401, 402, 403, 404])
def test_max_and_skip_public_step_equals_the_direct_one(frame_limit, monkeypatch):
    """The fallback for an ale-py without the private attributes the direct path reads."""
    def make():
        return MaxAndSkipEnv(gym.make("BreakoutNoFrameskip-v4", max_num_frames_per_episode=frame_limit), skip=4)

    direct = make()
    monkeypatch.setattr(dqn_core.envs.atari, "_emulator", lambda env: None)
    public = make()
    assert direct.direct and not public.direct
    seen = lockstep(public, direct, 700, seed=frame_limit)
    assert seen["rewards"] > 0 and seen["terminated" if frame_limit == 108_000 else "truncated"] >= 1


# --- EpisodicLifeEnv -------------------------------------------------------------


def test_episodic_life_on_breakout():
    env = EpisodicLifeEnv(MaxAndSkipEnv(raw("BreakoutNoFrameskip-v4")))
    ale = env.unwrapped.ale
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    assert ale.lives() == 5
    life_losses = 0
    for _ in range(5000):
        lives_before = ale.lives()
        _, _, terminated, truncated, info = env.step(int(rng.integers(4)))
        assert not truncated
        if not terminated:
            continue
        if env.was_real_done:
            assert ale.game_over()
            break
        # A life was lost: terminated for learning, but the game goes on.
        life_losses += 1
        assert not ale.game_over()
        assert ale.lives() == lives_before - 1
        frame_before = ale.getEpisodeFrameNumber()
        env.reset()
        assert ale.lives() == lives_before - 1  # reset() did not restart the game
        assert ale.getEpisodeFrameNumber() > frame_before
    else:
        pytest.fail("the random Breakout game never ended")
    assert life_losses == 4
    env.reset()
    assert ale.lives() == 5 and ale.getEpisodeFrameNumber() == 0  # a real reset


def test_episodic_life_reset_with_seed_is_a_real_reset():
    env = EpisodicLifeEnv(raw("BreakoutNoFrameskip-v4"))
    env.reset(seed=0)
    env.step(1)
    env.reset(seed=1)
    assert env.unwrapped.ale.getEpisodeFrameNumber() == 0


# --- FireResetEnv ----------------------------------------------------------------


def test_fire_reset_presses_fire_then_action_2():
    recorder = Recorder(raw("BreakoutNoFrameskip-v4"))
    env = FireResetEnv(recorder)
    _, info = env.reset(seed=0)
    assert recorder.actions == [1, 2]
    assert info["episode_frame_number"] == 2


def test_fire_reset_is_applied_only_to_games_with_fire():
    for env_id, has_fire in [
        ("PongNoFrameskip-v4", True),
        ("BreakoutNoFrameskip-v4", True),
        ("FreewayNoFrameskip-v4", False),
    ]:
        meanings = raw(env_id).unwrapped.get_action_meanings()
        assert ("FIRE" in meanings) is has_fire
        assert (FireResetEnv in wrapper_chain(make_atari_env(env_id))) is has_fire


# --- ClipRewardEnv ---------------------------------------------------------------


def clipped_vs_raw(env_id: str, steps: int) -> list[tuple[float, float]]:
    recorder = Recorder(MaxAndSkipEnv(raw(env_id)))
    env = ClipRewardEnv(recorder)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    pairs = []
    for _ in range(steps):
        before = len(recorder.rewards)
        _, reward, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        pairs.append((float(sum(recorder.rewards[before:])), reward))
        if terminated or truncated:
            env.reset()
    return pairs


@pytest.mark.parametrize("env_id", ["PongNoFrameskip-v4", "SpaceInvadersNoFrameskip-v4"])
def test_clip_reward_is_the_sign(env_id):
    pairs = clipped_vs_raw(env_id, 150)
    assert any(r != 0 for r, _ in pairs)
    for raw_reward, clipped in pairs:
        assert isinstance(clipped, float)
        assert clipped in (-1.0, 0.0, 1.0)
        assert clipped == np.sign(raw_reward)
    if env_id.startswith("SpaceInvaders"):
        assert any(r > 1 for r, _ in pairs)  # aliens are worth 5-30 points: clipping bites


# --- WarpFrame and FrameStack ----------------------------------------------------


def test_warp_frame_shape_dtype_and_pixels():
    recorder = Recorder(raw("PongNoFrameskip-v4"))
    env = WarpFrame(recorder)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(0)
    assert obs.shape == (84, 84) and obs.dtype == np.uint8
    assert env.observation_space == gym.spaces.Box(0, 255, (84, 84), np.uint8)
    gray = cv2.cvtColor(recorder.frames[-1], cv2.COLOR_RGB2GRAY)
    assert np.array_equal(obs, cv2.resize(gray, (84, 84), interpolation=cv2.INTER_AREA))


def test_make_atari_env_observations():
    env = make_atari_env("PongNoFrameskip-v4", seed=0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    assert env.observation_space.shape == (4, 84, 84)
    assert env.observation_space.dtype == np.uint8
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)

    obs, _ = make_atari_env("PongNoFrameskip-v4", frame_stack=1).reset(seed=0)
    assert obs.shape == (1, 84, 84)
    obs, _ = make_atari_env("PongNoFrameskip-v4", frame_stack=0, screen_size=64).reset(seed=0)
    assert obs.shape == (64, 64)


def test_frame_stack_repeats_first_frame_shifts_and_never_aliases():
    frames = Recorder(WarpFrame(raw("PongNoFrameskip-v4")))
    env = FrameStack(frames, k=4)
    first, _ = env.reset(seed=0)
    assert first.shape == (4, 84, 84) and first.dtype == np.uint8
    for i in range(4):
        assert np.array_equal(first[i], frames.frames[0])  # repeated, not zeros

    returned, snapshots = [first], [first.copy()]
    for _ in range(10):
        obs, *_ = env.step(2)
        old = returned[-1]
        assert np.array_equal(obs[:-1], old[1:])
        assert np.array_equal(obs[-1], frames.frames[-1])
        assert not np.shares_memory(obs, old)
        returned.append(obs)
        snapshots.append(obs.copy())
    for obs, snapshot in zip(returned, snapshots, strict=True):
        assert np.array_equal(obs, snapshot)  # later steps did not overwrite it
    assert not np.array_equal(returned[0], returned[-1])  # the frames did change


# --- make_atari_env: env ids, order, seeding -------------------------------------


def test_wrapper_order():
    chain = wrapper_chain(make_atari_env("BreakoutNoFrameskip-v4"))
    ours = [t for t in chain if t.__module__.startswith("dqn_core.")]
    assert ours == [
        FrameStack,
        ClipRewardEnv,
        WarpFrame,
        FireResetEnv,
        EpisodicLifeEnv,
        EpisodeStats,
        MaxAndSkipEnv,
        NoopResetEnv,
    ]
    assert chain[-1] is ale_py.env.AtariEnv
    chain = wrapper_chain(make_atari_env("BreakoutNoFrameskip-v4", episodic_life=False, clip_reward=False))
    assert EpisodicLifeEnv not in chain and ClipRewardEnv not in chain


@pytest.mark.parametrize("env_id", ["ALE/Pong-v5", "PongNoFrameskip-v4"])
def test_no_native_frameskip_and_no_sticky_actions(env_id):
    env = make_atari_env(env_id)
    assert env.unwrapped._frameskip == 1
    assert env.unwrapped.ale.getFloat("repeat_action_probability") == 0.0
    _, info = env.reset(seed=0)
    frame = info["episode_frame_number"]
    obs, _, _, _, info = env.step(0)
    assert info["episode_frame_number"] - frame == 4  # frame skipping happens once
    assert obs.shape == (4, 84, 84)


def test_plain_v5_would_skip_and_be_sticky():
    # Documents why make_atari_env overrides the v5 defaults.
    env = raw("ALE/Pong-v5")
    assert env.unwrapped._frameskip == 4
    assert env.unwrapped.ale.getFloat("repeat_action_probability") == pytest.approx(0.25)


def test_seed_makes_runs_reproducible():
    def rollout() -> list[np.ndarray]:
        env = make_atari_env("BreakoutNoFrameskip-v4", seed=7)
        obs, _ = env.reset(seed=7)
        out = [obs]
        for _ in range(30):
            obs, *_ = env.step(env.action_space.sample())
            out.append(obs)
        return out

    assert all(np.array_equal(a, b) for a, b in zip(rollout(), rollout(), strict=True))


def test_unknown_env_id_suggests_a_close_match_and_the_list_command():
    with pytest.raises(ValueError) as err:
        make_atari_env("Pongg-v4")
    message = str(err.value)
    assert "'Pongg-v4'" in message and "PongNoFrameskip-v4" in message
    assert "python scripts/list_envs.py" in message and "\n" not in message

    with pytest.raises(ValueError, match="ALE/Breakout-v5"):
        make_atari_env("ALE/Brekout-v5")
    with pytest.raises(ValueError, match="scripts/list_envs.py"):
        make_atari_env("Pong-v4")  # an Atari id, but with random frame skipping
    with pytest.raises(ValueError, match="not an Atari game; use algos/dqn_cartpole.py"):
        make_atari_env("CartPole-v1")


def test_list_atari_env_ids():
    ids = list_atari_env_ids()
    assert ids == sorted(ids)
    assert "PongNoFrameskip-v4" in ids and "ALE/Pong-v5" in ids
    assert all(i.endswith("NoFrameskip-v4") or i.startswith("ALE/") for i in ids)
    assert "Pong-v4" not in ids and "PongNoFrameskip-v0" not in ids


# --- EpisodeStats through the full pipeline --------------------------------------


@pytest.mark.parametrize("env_id, lives", [("BreakoutNoFrameskip-v4", 5), ("SpaceInvadersNoFrameskip-v4", 3)])
def test_episode_info_only_at_real_game_over_with_raw_return(env_id, lives):
    env = make_atari_env(env_id, seed=1)
    stats = find_wrapper(env, EpisodeStats)
    noops = find_wrapper(env, NoopResetEnv)
    recorder = Recorder(stats.env)  # sees every agent step of the game, raw rewards
    stats.env = recorder

    env.reset(seed=1)
    assert env.unwrapped.ale.lives() == lives
    life_losses = 0
    clipped_rewards = []
    for _ in range(5000):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        clipped_rewards.append(reward)
        if "episode" in info:
            break
        if terminated or truncated:
            life_losses += 1
            env.reset()
    else:
        pytest.fail("the random game never ended")

    assert terminated and life_losses == lives - 1
    assert recorder.resets == 1  # life losses never reset the emulator
    assert env.unwrapped.ale.game_over()
    episode = info["episode"]
    assert isinstance(episode["r"], float) and isinstance(episode["l"], int)
    assert episode["r"] == sum(recorder.rewards) > 0  # no-ops score nothing in these games
    assert episode["l"] == info["episode_frame_number"] == env.unwrapped.ale.getEpisodeFrameNumber()
    # Every agent step is 4 frames, except the last, which the game over may cut short.
    most = noops.last_noops + 4 * len(recorder.rewards)
    assert most - 3 <= episode["l"] <= most
    assert set(clipped_rewards) <= {-1.0, 0.0, 1.0}
    if env_id.startswith("SpaceInvaders"):
        assert episode["r"] > sum(clipped_rewards)  # the return is not clipped

    env.reset()
    assert recorder.resets == 2 and env.unwrapped.ale.lives() == lives
    # Counters restarted: only the reset's no-op and FIRE frames are counted.
    assert stats.episode_frames == noops.last_noops + 4 * len(recorder.rewards) > 0
    assert stats.episode_return == sum(recorder.rewards)


def test_episode_return_counts_what_the_reset_noops_scored():
    env = make_atari_env("SkiingNoFrameskip-v4", seed=0)  # Skiing scores -1 per frame or so
    _, info = env.reset(seed=0)
    stats = find_wrapper(env, EpisodeStats)
    assert info["noop_reward"] < 0
    assert stats.episode_return == info["noop_reward"]
    assert stats.episode_frames == find_wrapper(env, NoopResetEnv).last_noops == info["episode_frame_number"]


def reference_atari_env(env_id: str, frame_limit: int) -> gym.Env:
    """make_atari_env's pipeline built the naive way: frame-by-frame steps, stats under everything."""
    env = EpisodeStats(gym.make(env_id, max_num_frames_per_episode=frame_limit))
    env = ReferenceMaxAndSkip(NoopResetEnv(env, noop_max=30), skip=4)
    env = FireResetEnv(EpisodicLifeEnv(env))
    return FrameStack(ClipRewardEnv(WarpFrame(env)), k=4)


@pytest.mark.slow
@pytest.mark.parametrize("frame_limit", [108_000, 503])
def test_make_atari_env_matches_the_naive_pipeline(frame_limit, monkeypatch):
    real_make = gym.make
    monkeypatch.setattr(gym, "make", lambda *a, **kw: real_make(*a, max_num_frames_per_episode=frame_limit, **kw))
    ours = make_atari_env("BreakoutNoFrameskip-v4", seed=3)
    monkeypatch.undo()
    reference = reference_atari_env("BreakoutNoFrameskip-v4", frame_limit)
    seen = lockstep(ours, reference, 1500, seed=3)
    assert seen["rewards"] > 0 and seen["terminated"] > 5  # life losses and game overs
    if frame_limit < 108_000:
        assert seen["truncated"] >= 3
