"""Dueling DQN (Wang et al. 2016): Q(s, a) = V(s) + A(s, a) - mean_a A(s, a), otherwise plain DQN.

    python algos/dueling_dqn_atari.py --env-id PongNoFrameskip-v4 --total-timesteps 10000000 \
        --buffer-size 10000 --learning-starts 100000 --exploration-fraction 0.1 \
        --exploration-final-eps 0.01 --device auto
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dqn_core.envs.atari import make_atari_env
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
    env_id: str = "PongNoFrameskip-v4"
    """Atari id, *NoFrameskip-v4 or ALE/*-v5 (list them: python scripts/list_envs.py)"""
    frame_stack: within(int, 1, 64) = 4
    """frames per observation"""
    total_timesteps: within(int, 1) = 10_000_000
    """agent steps to train for (each is 4 emulator frames)"""
    learning_rate: within(float, 0, above=True) = 1e-4
    """Adam learning rate"""
    adam_eps: within(float, 0, above=True) = 1e-8
    """Adam's epsilon, > 0 (torch's, SB3's and CleanRL's 1e-8; Dopamine's DQN and Rainbow's 1.5e-4)"""
    buffer_size: within(int, 1) = 10_000
    """replay buffer capacity in transitions (each frame is stored once: ~7.2 KB per transition)"""
    gamma: within(float, 0, 1) = 0.99
    """discount factor"""
    target_network_frequency: within(int, 1) = 1000
    """steps between copies of the online network into the target network"""
    batch_size: within(int, 1) = 32
    """transitions per gradient step (and at most --buffer-size)"""
    exploration_initial_eps: within(float, 0, 1) = 1.0
    """epsilon at the start of training"""
    exploration_final_eps: within(float, 0, 1) = 0.01
    """epsilon after the exploration phase"""
    exploration_fraction: within(float, 0, 1) = 0.1
    """fraction of total_timesteps over which epsilon decays linearly to its final value"""
    learning_starts: within(int, 0) = 100_000
    """steps of random-ish play before the first gradient step (at least --batch-size)"""
    train_frequency: within(int, 1) = 4
    """env steps between gradient steps"""
    loss: Literal["mse", "huber"] = "huber"
    """TD loss: Huber (smooth L1, as SB3) or mean squared error"""
    bf16: bool = False
    """compute the TD update under bfloat16 autocast (faster on CPUs with AMX and on recent GPUs)"""
    max_grad_norm: within(float, 0) = 10.0
    """clip the gradient's global norm to this (0 turns clipping off)"""
    eval_freq: within(int, 0) = 250_000
    """evaluate every this many steps (0: only at the end)"""
    eval_episodes: within(int, 1) = 5
    """full games (all lives, unclipped score) per evaluation"""
    eval_epsilon: within(float, 0, 1) = 0.0
    """epsilon of the evaluation policy (0: greedy)"""
    eval_max_steps: within(int, 1) = 27_000
    """step cap of one evaluation game, so a stuck policy cannot hang the run"""
    checkpoint_freq: within(int, 0) = 500_000
    """write a resumable checkpoint every this many steps (0: never)"""
    save_buffer: bool = False
    """put the replay buffer into the checkpoints (exact resume, ~7.2 KB per transition; without it a resume refills
    the buffer)"""
    resume: str | None = None
    """checkpoint to continue from; flags not given default to the values saved in it"""
    optimize_memory_usage: bool = True
    """accepted for SB3-style command lines: this buffer always stores each frame once"""
    swanlab: bool = False
    """accepted so that SB3-style command lines run unchanged (--no-swanlab); logging is TensorBoard only"""


if __name__ == "__main__":
    args = parse_args(Args)
    device = pick_device(args.device, bf16=args.bf16)
    seed_everything(args.seed, args.torch_deterministic)
    rng = np.random.default_rng(args.seed)

    env = make_atari_env(args.env_id, seed=args.seed, frame_stack=args.frame_stack)
    eval_env = make_atari_env(args.env_id, seed=args.seed + 10_000, frame_stack=args.frame_stack)
    n_actions = int(env.action_space.n)

    q_network = for_speed(NatureCNN(n_actions, in_channels=args.frame_stack, dueling=True), device)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, eps=args.adam_eps,
                                 fused=fused_adam(device))
    target_network = copy.deepcopy(q_network).requires_grad_(False)  # targets never get gradients

    rb = FrameReplayBuffer(args.buffer_size, stack=args.frame_stack, gamma=args.gamma, device=device, seed=args.seed)

    # What a checkpoint holds; a variant with more state (a schedule, a priority tree) adds one entry.
    checkpoint_parts = {"q_network": q_network, "target_network": target_network, "optimizer": optimizer,
                        "rng": rng, "env": env, "buffer": rb}
    experiment = Experiment(args, ALGO, checkpoint_parts, eval_env, device)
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

        # step and store; a life loss is terminated=True, but only a game over carries info["episode"]
        next_obs, reward, terminated, truncated, info = env.step(action)
        rb.add(obs, next_obs, action, reward, terminated, truncated)
        experiment.log_episode(global_step, info)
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
    env.close()
    eval_env.close()
