"""Rainbow (Hessel et al. 2018) on Atari from pixels, the whole loop in one file.

The six parts, each a few lines here: Double Q-learning (the online net picks a', the target net
values it), a dueling head, n-step returns, prioritized replay, a distributional C51 head, and noisy
linear layers in place of epsilon-greedy exploration. Hyperparameters are the paper's for Atari
(their frame counts divided by the 4 frames of an agent step).

    python algos/rainbow_atari.py --env-id PongNoFrameskip-v4 --total-timesteps 1000000 --device auto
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
from dqn_core.networks import RainbowDataEfficientCNN, RainbowNatureCNN, for_speed
from dqn_core.replay.prioritized import PrioritizedFrameReplayBuffer
from dqn_core.run import bf16_autocast, clip_grad_norm, fused_adam, parse_args, pick_device, seed_everything, within
from dqn_core.schedules import linear_schedule
from dqn_core.td import categorical_loss, categorical_target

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
    network: Literal["nature", "data-efficient"] = "nature"
    """the network: Nature DQN's (convs 32@8x8 s4, 64@4x4 s2, 64@3x3 s1, then 512 units, the paper's) or
    data-efficient Rainbow's (convs 32@5x5 s5, 64@5x5 s5, then 256 units; van Hasselt et al. 2019, for Atari 100k)"""
    total_timesteps: within(int, 1) = 10_000_000
    """agent steps to train for (each is 4 emulator frames)"""
    learning_rate: within(float, 0, above=True) = 6.25e-5
    """Adam learning rate (the paper's 0.0000625)"""
    adam_eps: within(float, 0, above=True) = 1.5e-4
    """Adam's epsilon (the paper's 1.5e-4)"""
    head_lr_scale: within(float, 0, above=True) = 1.0
    """learning rate of the fully connected head: --learning-rate times this (1: one rate, the paper's)"""
    buffer_size: within(int, 1) = 1_000_000
    """replay buffer capacity in transitions (the paper's 1M: ~7.2 GB)"""
    gamma: within(float, 0, 1) = 0.99
    """discount factor"""
    target_network_frequency: within(int, 1) = 8_000
    """steps between copies of the online network into the target network (the paper's 32k frames)"""
    batch_size: within(int, 1) = 32
    """transitions per gradient step (and at most --buffer-size)"""
    learning_starts: within(int, 0) = 20_000
    """steps of play before the first gradient step (the paper's 80k frames) (at least --batch-size)"""
    train_frequency: within(int, 1) = 4
    """env steps between gradient steps"""
    n_step: within(int, 1, 100) = 3
    """steps of reward summed before bootstrapping"""
    per_alpha: within(float, 0, 1) = 0.5
    """priority exponent: P(i) ~ p_i^alpha, p = the transition's cross-entropy loss + eps"""
    per_beta0: within(float, 0, 1) = 0.4
    """importance-sampling exponent at the start, moved linearly to --per-beta-end by the end of training"""
    per_beta_end: within(float, 0, 1) = 1.0
    """importance-sampling exponent at the end of training (the PER paper's 1; Dopamine's 0.5 = --per-beta0)"""
    per_weights: Literal["batch-max", "buffer-min"] = "batch-max"
    """importance weights divided by the batch's largest (Dopamine's, CleanRL's) or the buffer's largest possible one"""
    per_eps: within(float, 0, above=True) = 1e-6
    """added to each priority so that none is 0"""
    atoms: within(int, 2, 1001) = 51
    """atoms of the return distribution (C51)"""
    v_min: within(float, -1e6, 1e6) = -10.0
    """lowest value of the distribution's support (rewards are clipped to [-1, 1])"""
    v_max: within(float, -1e6, 1e6) = 10.0
    """highest value of the support (and above --v-min)"""
    noisy_sigma0: within(float, 0) = 0.5
    """initial noise scale of the noisy layers, sigma = sigma0 / sqrt(fan-in)"""
    exploration_steps: within(int, 0) = 0
    """steps over which epsilon-greedy on top of the noisy policy falls from 1 to --exploration-final-eps
    (0: none, the paper's; Dopamine's Rainbow, which has no noisy layers, falls to 0.01 over 250k steps)"""
    exploration_final_eps: within(float, 0, 1) = 0.0
    """epsilon of that layer after --exploration-steps (0: the noise alone explores from there)"""
    bf16: bool = False
    """compute the update under bfloat16 autocast (faster on CPUs with AMX and on recent GPUs)"""
    max_grad_norm: within(float, 0) = 10.0
    """clip the gradient's global norm to this (0 turns clipping off)"""
    eval_freq: within(int, 0) = 250_000
    """evaluate every this many steps (0: only at the end)"""
    eval_episodes: within(int, 1) = 10
    """full games (all lives, unclipped score) per evaluation"""
    eval_epsilon: within(float, 0, 1) = 0.0
    """epsilon of the evaluation policy (0: greedy, with the noise-free network)"""
    eval_max_steps: within(int, 1) = 27_000
    """step cap of one evaluation game, so a stuck policy cannot hang the run"""
    checkpoint_freq: within(int, 0) = 250_000
    """write a resumable checkpoint every this many steps (0: never)"""
    save_buffer: bool = False
    """put the replay buffer and its priorities into the checkpoints (exact resume, ~7.2 KB per transition)"""
    resume: str | None = None
    """checkpoint to continue from; flags not given default to the values saved in it"""


if __name__ == "__main__":
    args = parse_args(Args)
    device = pick_device(args.device, bf16=args.bf16)
    seed_everything(args.seed, args.torch_deterministic)
    rng = np.random.default_rng(args.seed)

    env = make_atari_env(args.env_id, seed=args.seed, frame_stack=args.frame_stack)
    eval_env = make_atari_env(args.env_id, seed=args.seed + 10_000, frame_stack=args.frame_stack)
    n_actions = int(env.action_space.n)

    cnn = RainbowDataEfficientCNN if args.network == "data-efficient" else RainbowNatureCNN
    q_network = for_speed(cnn(n_actions, in_channels=args.frame_stack, atoms=args.atoms, v_min=args.v_min,
                              v_max=args.v_max, sigma0=args.noisy_sigma0), device)
    head_lr = args.learning_rate * args.head_lr_scale
    optimizer = torch.optim.Adam([{"params": q_network.torso.parameters()},
                                  {"params": q_network.head.parameters(), "lr": head_lr}],
                                 lr=args.learning_rate, eps=args.adam_eps, fused=fused_adam(device))
    target_network = copy.deepcopy(q_network).requires_grad_(False)  # targets never get gradients

    rb = PrioritizedFrameReplayBuffer(args.buffer_size, stack=args.frame_stack, gamma=args.gamma, n_step=args.n_step,
                                      alpha=args.per_alpha, eps=args.per_eps, weights=args.per_weights, device=device,
                                      seed=args.seed)

    # What a checkpoint holds; the noise of the noisy layers is part of each network's state.
    checkpoint_parts = {"q_network": q_network, "target_network": target_network, "optimizer": optimizer,
                        "rng": rng, "env": env, "buffer": rb}
    experiment = Experiment(args, ALGO, checkpoint_parts, eval_env, device)
    experiment.monitor("dead_units", "first_layer")  # dead ReLUs, the first layer's drift (dqn_core.monitors)
    experiment.monitor("priority_weights", "adam_epsilon_bound")  # how far the IS weights scale the loss down
    # 0 or --resume's step; the episode in progress if the env was restored, else a new one; when learning starts
    start_step, obs, learning_starts = experiment.begin()
    batch = torch.arange(args.batch_size, device=device)

    for global_step in range(start_step, args.total_timesteps):
        # act: at random until learning starts (as DQN's epsilon = 1 start does), then greedy on the noisy online
        # network: the noise does the exploring, with an optional epsilon-greedy layer on top (--exploration-steps;
        # a resumed run refills with its own policy)
        epsilon = linear_schedule(1.0, args.exploration_final_eps, args.exploration_steps, global_step)
        if global_step < args.learning_starts or (epsilon > 0 and rng.random() < epsilon):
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

        # train: one distributional TD step every train_frequency env steps
        if global_step >= learning_starts:
            if global_step % args.train_frequency == 0:
                beta = linear_schedule(args.per_beta0, args.per_beta_end, args.total_timesteps, global_step)
                data = rb.sample(args.batch_size, beta)  # n-step returns, prioritized
                with bf16_autocast(device, args.bf16):
                    with torch.no_grad():  # the target is a fixed distribution: no gradient flows into it
                        next_action = q_network(data.next_obs).argmax(dim=1)  # double: the online net picks a'
                        next_probs = target_network.log_probs(data.next_obs)[batch, next_action].exp()
                        target = categorical_target(data.rewards, data.discounts, next_probs, q_network.support)
                    log_probs = q_network.log_probs(data.obs)[batch, data.actions]
                    losses = categorical_loss(log_probs, target)  # cross-entropy, one per transition
                    loss = (data.weights * losses).mean()  # weighted: sampling was not uniform
                rb.update_priorities(data.indices, losses.detach())
                optimizer.zero_grad()
                loss.backward()
                grad_norm = clip_grad_norm(q_network.parameters(), args.max_grad_norm)  # its norm before, or None
                optimizer.step()
                q_network.reset_noise()  # fresh noise for the next steps of acting and the next update
                target_network.reset_noise()
                experiment.log_train(loss, (log_probs.detach().exp() * q_network.support).sum(dim=1), grad_norm)

            # sync target: a hard copy every target_network_frequency steps
            if global_step % args.target_network_frequency == 0:
                target_network.load_state_dict(q_network.state_dict())

        # log, evaluate, checkpoint
        experiment.after_step(global_step + 1, obs, epsilon)
    experiment.finish()
    env.close()
    eval_env.close()
