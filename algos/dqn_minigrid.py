"""DQN on MiniGrid from the agent's own 7x7 view, one view or a stack of the last few, in one file.

    python algos/dqn_minigrid.py                                  # MiniGrid-MemoryS7-v0, one view
    python algos/dqn_minigrid.py --frame-stack 4                  # the last 4 views

Needs the minigrid extra: pip install -e ".[minigrid]". The Memory tasks show the agent an object
that it must remember until the end of a corridor; this file is the memoryless baseline for
algos/drqn_minigrid.py (a diff of the two shows the recurrence). Evaluations report the success rate
(eval_extras.csv, TensorBoard eval/success).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dqn_core.envs.minigrid import make_minigrid_env
from dqn_core.evaluation import greedy_action
from dqn_core.experiment import Experiment
from dqn_core.networks import QNetwork, for_speed
from dqn_core.replay.buffers import ReplayBuffer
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
    env_id: str = "MiniGrid-MemoryS7-v0"
    """a MiniGrid id, e.g. MiniGrid-MemoryS7-v0 (the smallest Memory task) or MiniGrid-MemoryS9-v0"""
    n_actions: within(int, 1, 7) = 3
    """how many of MiniGrid's actions the agent may use: 3 (left, right, forward) or up to 7"""
    view_size: within(int, 3, 15) = 7
    """side of the agent's square view, odd (MiniGrid's 7; 3 makes MemoryS9 demand memory: the cue is out of view
    long before the choice)"""
    one_hot: bool = False
    """each view cell's object, colour and state as one-hot codes, not MiniGrid's integers (a key and a ball are then
    two categories, not the numbers 5 and 6)"""
    frame_stack: within(int, 1, 64) = 1
    """views per observation (the last k, stacked)"""
    hidden: tuple[int, ...] = (128, 128)
    """sizes of the MLP's hidden layers, each in [1, 4096]"""
    total_timesteps: within(int, 1) = 300_000
    """environment steps to train for"""
    learning_rate: within(float, 0, above=True) = 1e-4
    """Adam learning rate"""
    buffer_size: within(int, 1) = 100_000
    """replay buffer capacity in transitions (and it must fit in memory)"""
    gamma: within(float, 0, 1) = 0.99
    """discount factor"""
    target_network_frequency: within(int, 1) = 1000
    """steps between copies of the online network into the target network"""
    batch_size: within(int, 1) = 32
    """transitions per gradient step (and at most --buffer-size)"""
    exploration_initial_eps: within(float, 0, 1) = 1.0
    """epsilon at the start of training"""
    exploration_final_eps: within(float, 0, 1) = 0.05
    """epsilon after the exploration phase"""
    exploration_fraction: within(float, 0, 1) = 0.3
    """fraction of total_timesteps over which epsilon decays linearly to its final value"""
    learning_starts: within(int, 0) = 10_000
    """steps of random-ish play before the first gradient step (at least --batch-size)"""
    train_frequency: within(int, 1) = 4
    """env steps between gradient steps"""
    loss: Literal["mse", "huber"] = "huber"
    """TD loss: Huber (smooth L1, as SB3) or mean squared error"""
    bf16: bool = False
    """compute the TD update under bfloat16 autocast (faster on CPUs with AMX and on recent GPUs)"""
    max_grad_norm: within(float, 0) = 10.0
    """clip the gradient's global norm to this (0 turns clipping off)"""
    eval_freq: within(int, 0) = 25_000
    """evaluate every this many steps (0: only at the end)"""
    eval_episodes: within(int, 1) = 50
    """episodes per evaluation (many: the success rate is the number to read)"""
    eval_epsilon: within(float, 0, 1) = 0.0
    """epsilon of the evaluation policy (0: greedy)"""
    eval_max_steps: within(int, 1) = 10_000
    """step cap of one evaluation episode (MiniGrid's own step limit ends one first)"""
    checkpoint_freq: within(int, 0) = 50_000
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
        return make_minigrid_env(args.env_id, seed, frame_stack=args.frame_stack, n_actions=args.n_actions,
                                 view_size=args.view_size, one_hot=args.one_hot)

    env, eval_env = make_env(args.seed), make_env(args.seed + 10_000)
    obs_shape, n_actions = env.observation_space.shape, int(env.action_space.n)

    q_network = for_speed(QNetwork(int(np.prod(obs_shape)), n_actions, hidden=args.hidden), device)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, fused=fused_adam(device))
    target_network = copy.deepcopy(q_network).requires_grad_(False)  # targets never get gradients

    rb = ReplayBuffer(args.buffer_size, obs_shape, obs_dtype=np.uint8, gamma=args.gamma, device=device, seed=args.seed)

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

        # step and store; MiniGrid's step limit is a truncation, reaching an object a termination
        next_obs, reward, terminated, truncated, info = env.step(action)
        rb.add(obs, next_obs, action, reward, terminated, truncated)
        experiment.log_episode(global_step, info)  # info["episode"]["success"]: 1 if the right object was reached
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
