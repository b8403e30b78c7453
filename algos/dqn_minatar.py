"""DQN on MinAtar (Young & Tian 2019) with the package's own settings, the whole loop in one file.

    python algos/dqn_minatar.py --env-id MinAtar/Breakout-v0 --total-timesteps 1000000

Needs the minatar extra: pip install -e ".[minatar]". Every default below is the MinAtar package's
examples/dqn.py (network, replay, RMSprop, exploration, target sync) unless its docstring says
otherwise; one step is one frame (MinAtar has no frame skip).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dqn_core.envs.minatar import make_minatar_env
from dqn_core.evaluation import greedy_action
from dqn_core.experiment import Experiment
from dqn_core.networks import MinAtarCNN, for_speed
from dqn_core.replay.buffers import FrameReplayBuffer
from dqn_core.run import clip_grad_norm, parse_args, pick_device, seed_everything, within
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
    env_id: str = "MinAtar/Breakout-v0"
    """MinAtar/<Asterix|Breakout|Freeway|Seaquest|SpaceInvaders>-v0 (all 6 actions, as the paper), -v1 (minimal set)"""
    frame_stack: within(int, 1, 64) = 1
    """frames per observation (1: the paper's; MinAtar's channels already show motion trails)"""
    max_episode_steps: within(int, 1) = 27_000
    """truncate an episode after this many steps (only Freeway ends itself, at 2,500; the paper has no cap; 27,000 is
    the Atari convention, so a policy that never loses cannot hang a run)"""
    total_timesteps: within(int, 1) = 5_000_000
    """agent steps (= frames) to train for (the paper's budget: 5M)"""
    hidden_units: within(int, 0, 4096) = 128
    """units of the fully connected hidden layer (0: none, as Dopamine's MinAtar networks)"""
    learning_rate: within(float, 0, above=True) = 2.5e-4
    """RMSprop step size"""
    rmsprop_alpha: within(float, 0, 1) = 0.95
    """decay of RMSprop's running means of the gradient and of its square"""
    rmsprop_momentum: within(float, 0, 1) = 0.0
    """heavy-ball momentum (0: the paper's; the "gradient momentum 0.95" of DQN's RMSprop is the decay of its
    running mean gradient, which centered RMSprop takes from --rmsprop-alpha)"""
    rmsprop_eps: within(float, 0, above=True) = 0.01
    """RMSprop's minimum squared gradient (centered RMSprop, as the paper)"""
    buffer_size: within(int, 1) = 100_000
    """replay buffer capacity in transitions (each frame is stored once: 100-1000 bytes per transition)"""
    gamma: within(float, 0, 1) = 0.99
    """discount factor"""
    target_network_frequency: within(int, 1) = 1000
    """steps between copies of the online network into the target network"""
    batch_size: within(int, 1) = 32
    """transitions per gradient step (and at most --buffer-size)"""
    exploration_initial_eps: within(float, 0, 1) = 1.0
    """epsilon when learning starts (every action before it is random)"""
    exploration_final_eps: within(float, 0, 1) = 0.1
    """epsilon after the exploration phase"""
    exploration_steps: within(int, 0) = 100_000
    """steps after --learning-starts over which epsilon decays linearly to its final value"""
    learning_starts: within(int, 0) = 5000
    """steps of random play before the first gradient step (at least --batch-size)"""
    train_frequency: within(int, 1) = 1
    """env steps between gradient steps"""
    loss: Literal["mse", "huber"] = "huber"
    """TD loss: Huber (smooth L1, as the paper) or mean squared error"""
    max_grad_norm: within(float, 0) = 0.0
    """clip the gradient's global norm to this (0: off, as the paper)"""
    eval_freq: within(int, 0) = 250_000
    """evaluate every this many steps (0: only at the end)"""
    eval_episodes: within(int, 1) = 20
    """full episodes per evaluation"""
    eval_epsilon: within(float, 0, 1) = 0.0
    """epsilon of the evaluation policy (0: greedy)"""
    eval_max_steps: within(int, 1) = 27_000
    """step cap of one evaluation episode, so a stuck policy cannot hang the run"""
    checkpoint_freq: within(int, 0) = 500_000
    """write a resumable checkpoint every this many steps (0: never)"""
    save_buffer: bool = False
    """put the replay buffer into the checkpoints (exact resume; without it a resume refills the buffer)"""
    resume: str | None = None
    """checkpoint to continue from; flags not given default to the values saved in it"""


if __name__ == "__main__":
    args = parse_args(Args)
    device = pick_device(args.device)
    seed_everything(args.seed, args.torch_deterministic)
    rng = np.random.default_rng(args.seed)

    def make_env(seed: int):
        return make_minatar_env(args.env_id, seed, frame_stack=args.frame_stack,
                                max_episode_steps=args.max_episode_steps)

    env, eval_env = make_env(args.seed), make_env(args.seed + 10_000)
    n_actions = int(env.action_space.n)
    frame_shape = env.observation_space.shape[1:]  # (channels, 10, 10)

    q_network = for_speed(MinAtarCNN(n_actions, args.frame_stack * frame_shape[0], hidden=args.hidden_units), device)
    optimizer = torch.optim.RMSprop(q_network.parameters(), lr=args.learning_rate, alpha=args.rmsprop_alpha,
                                    eps=args.rmsprop_eps, momentum=args.rmsprop_momentum, centered=True)
    target_network = copy.deepcopy(q_network).requires_grad_(False)  # targets never get gradients

    rb = FrameReplayBuffer(args.buffer_size, frame_shape=frame_shape, stack=args.frame_stack, gamma=args.gamma,
                           device=device, seed=args.seed)

    # What a checkpoint holds; a variant with more state (a schedule, a priority tree) adds one entry.
    checkpoint_parts = {"q_network": q_network, "target_network": target_network, "optimizer": optimizer,
                        "rng": rng, "env": env, "buffer": rb}
    experiment = Experiment(args, ALGO, checkpoint_parts, eval_env, device)
    experiment.monitor("dead_units", "first_layer")  # dead ReLUs, the first layer's drift (dqn_core.monitors)
    # 0 or --resume's step; the episode in progress if the env was restored, else a new one; when learning starts
    start_step, obs, learning_starts = experiment.begin()

    for global_step in range(start_step, args.total_timesteps):
        # act: uniformly random for the first --learning-starts steps, then epsilon-greedy on the online
        # network (the schedule counts from --learning-starts, so a resume keeps its epsilon)
        epsilon = 1.0 if global_step < args.learning_starts else linear_schedule(
            args.exploration_initial_eps, args.exploration_final_eps, args.exploration_steps,
            global_step - args.learning_starts)
        if rng.random() < epsilon:
            action = int(rng.integers(n_actions))
        else:
            action = greedy_action(q_network, obs, device)

        # step and store; the game's end is terminated=True, --max-episode-steps truncated=True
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
