"""DQN on Crafter, the open-world stand-in for Minecraft, the whole loop in one file (dqn_atari.py's loop).

    python algos/dqn_crafter.py                                  # 1M steps, the Crafter paper's budget
    python algos/dqn_crafter.py --total-timesteps 100000 --color

Needs the crafter extra: pip install -e ".[crafter]". Each evaluation reports, besides the return,
every achievement's success rate and the Crafter score (eval_extras.csv, TensorBoard eval/); at the
end the run prints the paper's number: the score over all training episodes.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dqn_core.envs.crafter import make_crafter_env, summarize, training_summary
from dqn_core.evaluation import greedy_action
from dqn_core.experiment import Experiment
from dqn_core.networks import NatureCNN, for_speed
from dqn_core.replay.buffers import FrameReplayBuffer
from dqn_core.run import bf16_autocast, clip_grad_norm, fused_adam, parse_args, pick_device, seed_everything, within
from dqn_core.schedules import linear_schedule
from dqn_core.td import dqn_loss, td_target

ALGO = Path(__file__).stem


@dataclass
class Args:
    exp_name: str = ALGO
    """name of this experiment (part of the run folder name; no path separators)"""
    seed: within(int, 0, 2**32 - 1) = 1
    """seed of python, numpy, torch and the env"""
    torch_deterministic: bool = True
    """on CUDA, deterministic cuDNN kernels (CPU runs repeat exactly for a given seed either way)"""
    device: str = "auto"
    """auto, cpu, cuda, cuda:N or mps (auto: CUDA, then MPS, then the CPU)"""
    output_dir: str = "runs"
    """folder that holds one sub-folder per run"""
    run_name: str | None = None
    """name of the run folder, no path separators (None: <env>__<exp>__<seed>__<time>)"""
    env_id: str = "dqn/Crafter-v0"
    """the env: Crafter, registered by dqn_core.envs.crafter (the only one this file plays)"""
    color: bool = False
    """keep the 64x64 frames in color (3 channels each) instead of grayscale"""
    episode_length: within(int, 1) = 10_000
    """steps after which Crafter truncates an episode (the benchmark's 10k)"""
    frame_stack: within(int, 1, 64) = 4
    """frames per observation"""
    total_timesteps: within(int, 1) = 1_000_000
    """agent steps to train for (the Crafter benchmark's budget is 1M)"""
    learning_rate: within(float, 0, above=True) = 1e-4
    """Adam learning rate"""
    buffer_size: within(int, 1) = 100_000
    """replay buffer capacity in transitions (each frame is stored once: ~4.1 KB per gray transition)"""
    gamma: within(float, 0, 1) = 0.99
    """discount factor"""
    target_network_frequency: within(int, 1) = 2000
    """steps between copies of the online network into the target network"""
    batch_size: within(int, 1) = 32
    """transitions per gradient step (and at most --buffer-size)"""
    exploration_initial_eps: within(float, 0, 1) = 1.0
    """epsilon at the start of training"""
    exploration_final_eps: within(float, 0, 1) = 0.01
    """epsilon after the exploration phase"""
    exploration_fraction: within(float, 0, 1) = 0.1
    """fraction of total_timesteps over which epsilon decays linearly to its final value"""
    learning_starts: within(int, 0) = 20_000
    """steps of random-ish play before the first gradient step (at least --batch-size)"""
    train_frequency: within(int, 1) = 4
    """env steps between gradient steps"""
    loss: Literal["mse", "huber"] = "huber"
    """TD loss: Huber (smooth L1, as SB3) or mean squared error"""
    bf16: bool = False
    """compute the TD update under bfloat16 autocast (faster on CPUs with AMX and on recent GPUs)"""
    max_grad_norm: within(float, 0) = 10.0
    """clip the gradient's global norm to this (0 turns clipping off)"""
    eval_freq: within(int, 0) = 100_000
    """evaluate every this many steps (0: only at the end)"""
    eval_episodes: within(int, 1) = 10
    """full episodes (until death or --episode-length steps) per evaluation"""
    eval_epsilon: within(float, 0, 1) = 0.0
    """epsilon of the evaluation policy (0: greedy)"""
    eval_max_steps: within(int, 1) = 10_000
    """step cap of one evaluation episode (Crafter ends one at --episode-length itself; a capped episode
    counts no achievements)"""
    checkpoint_freq: within(int, 0) = 100_000
    """write a resumable checkpoint every this many steps (0: never)"""
    save_buffer: bool = False
    """put the replay buffer into the checkpoints (exact resume; without it a resume refills the buffer)"""
    resume: str | None = None
    """checkpoint to continue from; flags not given default to the values saved in it"""


if __name__ == "__main__":
    args = parse_args(Args)
    device = pick_device(args.device, bf16=args.bf16)
    seed_everything(args.seed, args.torch_deterministic)
    rng = np.random.default_rng(args.seed)

    def make_env(seed: int):
        return make_crafter_env(seed, env_id=args.env_id, frame_stack=args.frame_stack, color=args.color,
                                length=args.episode_length)

    env, eval_env = make_env(args.seed), make_env(args.seed + 10_000)
    n_actions = int(env.action_space.n)
    frame_shape = env.observation_space.shape[1:]  # (64, 64), or (3, 64, 64) in color

    q_network = for_speed(NatureCNN(n_actions, in_channels=args.frame_stack * (3 if args.color else 1),
                                    frame_size=frame_shape[-2:]), device)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, fused=fused_adam(device))
    target_network = copy.deepcopy(q_network).requires_grad_(False)  # targets never get gradients

    rb = FrameReplayBuffer(args.buffer_size, frame_shape=frame_shape, stack=args.frame_stack, gamma=args.gamma,
                           device=device, seed=args.seed)

    # What a checkpoint holds; a variant with more state (a schedule, a priority tree) adds one entry.
    checkpoint_parts = {"q_network": q_network, "target_network": target_network, "optimizer": optimizer,
                        "rng": rng, "env": env, "buffer": rb}
    # summarize: each evaluation's achievement success rates also give its Crafter score
    experiment = Experiment(args, ALGO, checkpoint_parts, eval_env, device, summarize=summarize)
    experiment.monitor("dead_units", "first_layer")  # dead ReLUs, the first layer's drift (dqn_core.monitors)
    # 0 or --resume's step; the episode in progress if the env was restored, else a new one; when learning starts
    start_step, obs, learning_starts = experiment.begin()

    for global_step in range(start_step, args.total_timesteps):
        # act: epsilon-greedy on the online network
        epsilon = linear_schedule(args.exploration_initial_eps, args.exploration_final_eps,
                                  args.exploration_fraction * args.total_timesteps, global_step)
        if rng.random() < epsilon:
            action = int(rng.integers(n_actions))
        else:
            action = greedy_action(q_network, obs, device)

        # step and store; death is terminated=True, the 10k-step limit truncated=True
        next_obs, reward, terminated, truncated, info = env.step(action)
        rb.add(obs, next_obs, action, reward, terminated, truncated)
        experiment.log_episode(global_step, info)  # info["episode"] carries the episode's achievements
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()

        # train: one TD step every train_frequency env steps
        if global_step >= learning_starts:
            if global_step % args.train_frequency == 0:
                data = rb.sample(args.batch_size)
                with bf16_autocast(device, args.bf16):
                    with torch.no_grad():  # the target is a fixed number: no gradient flows into it
                        next_q = target_network(data.next_obs)
                        target = td_target(data.rewards, data.discounts, next_q)
                    q_sa = q_network(data.obs).gather(1, data.actions.unsqueeze(1)).squeeze(1)
                    loss = dqn_loss(q_sa, target, args.loss)
                optimizer.zero_grad()
                loss.backward()
                grad_norm = clip_grad_norm(q_network.parameters(), args.max_grad_norm)  # its norm before, or None
                optimizer.step()
                experiment.log_train(loss, q_sa, grad_norm)

            # sync target: a hard copy every target_network_frequency steps
            if global_step % args.target_network_frequency == 0:
                target_network.load_state_dict(q_network.state_dict())

        # log, evaluate, checkpoint
        experiment.after_step(global_step + 1, obs, epsilon)
    experiment.finish()
    # the paper's number: success rates over every training episode of the run, and their score
    summary = training_summary(experiment.training_extras(), experiment.extras_episodes)
    if summary:
        experiment.log.message(summary)
    env.close()
    eval_env.close()
