"""Play full games with a trained model and write what the screen showed to a GIF or MP4.

    python scripts/render.py --env-id PongNoFrameskip-v4 \
        --model runs/<run>/checkpoints/dqn_atari_500000_steps.pt --output pong-500k.gif \
        --max-steps 1800 --render-every 6 --fps 20 --scale 2

It renders the emulator's RGB screen (not the 84x84 network input), one frame every
``--render-every`` agent steps, and prints each game's raw return. ``--model`` takes a model file
(``final_model.pt``, ``best_model/best_model.pt``) or a training checkpoint. Classic-control tasks
render too and MP4 needs imageio-ffmpeg: both come with ``pip install -e ".[render]"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import gymnasium as gym
import imageio.v2 as imageio
import numpy as np

from dqn_core.envs.common import episode_stats
from dqn_core.errors import UsageError
from dqn_core.evaluation import Policy
from dqn_core.experiment import env_for_model, load_model
from dqn_core.run import parse_args, pick_device, within


@dataclass
class Args:
    model: str
    """model file or checkpoint to play"""
    output: str = "replay.gif"
    """where to write the replay: .gif or .mp4"""
    env_id: str | None = None
    """env to play; None: the one the model was trained on"""
    max_steps: within(int, 1) = 1800
    """agent steps to play in all (games are restarted until this is reached, or --games)"""
    games: within(int, 1) = 1
    """stop after this many finished games"""
    render_every: within(int, 1) = 6
    """keep one screen every this many agent steps"""
    fps: within(int, 1, 100) = 20
    """frames per second of the replay"""
    scale: within(int, 1, 16) = 2
    """integer upscaling of the screen"""
    epsilon: within(float, 0, 1) = 0.0
    """probability of a random action (0: greedy)"""
    seed: within(int, 0, 2**32 - 1) = 0
    """seed of the env and the random actions"""
    device: str = "cpu"
    """auto, cpu, cuda, cuda:N or mps"""


if __name__ == "__main__":
    args = parse_args(Args)
    suffix = Path(args.output).suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise UsageError(f"--output must end in .gif or .mp4, got {args.output!r}")
    device = pick_device(args.device)
    q_network, saved = load_model(args.model, device)
    env_id = args.env_id or saved["env_id"]
    env = env_for_model(args.model, saved, env_id, seed=args.seed, render_mode="rgb_array")
    n_actions = int(env.action_space.n)

    rng = np.random.default_rng(args.seed)
    policy = Policy(q_network, device)  # carries a recurrent network's memory through each game
    frames, returns = [], []
    obs, _ = env.reset(seed=args.seed)
    for step in range(args.max_steps):
        if step % args.render_every == 0:
            try:
                screen = env.render()
            except gym.error.DependencyNotInstalled:  # gymnasium's classic-control renderer
                raise UsageError(f'rendering {env_id} needs pygame; install it with: pip install -e ".[render]"') \
                    from None
            frames.append(cv2.resize(screen, None, fx=args.scale, fy=args.scale, interpolation=cv2.INTER_NEAREST))
        q_values = policy.q_values(obs)
        action = int(rng.integers(n_actions)) if rng.random() < args.epsilon else int(q_values.argmax())
        obs, _, terminated, truncated, info = env.step(action)
        if "episode" in info:
            policy.reset()
            returns.append(info["episode"]["r"])
            print(f"game {len(returns)}: return {info['episode']['r']:+.1f}, {info['episode']['l']} frames")
            if len(returns) >= args.games:
                break
        if terminated or truncated:
            obs, _ = env.reset()
    if len(returns) < args.games:
        so_far = episode_stats(env).episode_return
        print(f"stopped by --max-steps {args.max_steps} in the middle of a game (return so far {so_far:+.1f})")
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    try:
        if suffix == ".gif":
            imageio.mimsave(args.output, frames, duration=1000 / args.fps, loop=0)
        else:
            imageio.mimsave(args.output, frames, fps=args.fps)
    except (ImportError, ValueError, RuntimeError):
        if suffix == ".mp4":
            raise UsageError('writing MP4 needs imageio-ffmpeg; install it with: pip install -e ".[render]"') from None
        raise
    print(f"wrote {len(frames)} frames to {args.output} ({Path(args.output).stat().st_size / 1e6:.2f} MB)")
    env.close()
