"""DQN on Pokemon Red through the PyBoy emulator, the whole loop in one file (dqn_atari.py's loop).

    python algos/dqn_pokemon_red.py --rom /path/to/PokemonRed.gb --state /path/to/start.state \
        --total-timesteps 500000 --learning-starts 20000
    tensorboard --logdir output/dqn_pokemon_red/tb

Bring your own legally obtained ROM: dqn ships none and downloads none. Needs the pyboy extra:
pip install -e ".[pyboy]". Start from a save state (``--state``) past the title menu, or every
episode begins at power-on. The rewards are shaping terms (new tiles, new maps, story flags,
badges, penalties for loops and for standing still), each with its flag; every evaluation writes
the tiles the agent visited, per map, to <run>/exploration/. ``unique_positions`` is the number to
watch (TensorBoard episode/ and eval/). ``algos/dqn_pokemon_red_pyboy.py`` is the same file under
the source document's name.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dqn_core.envs.pokemon import SCREEN, env_settings, make_pokemon_env, write_exploration_map
from dqn_core.evaluation import greedy_action
from dqn_core.experiment import Experiment
from dqn_core.networks import NatureCNN, for_speed
from dqn_core.replay.buffers import FrameReplayBuffer
from dqn_core.run import bf16_autocast, clip_grad_norm, fused_adam, parse_args, pick_device, seed_everything, within
from dqn_core.schedules import linear_schedule
from dqn_core.td import dqn_loss, td_target

ALGO = "dqn_pokemon_red"  # also when run as dqn_pokemon_red_pyboy.py: one algo, one checkpoint kind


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
    output_dir: str = "output"
    """folder that holds one sub-folder per run"""
    run_name: str | None = "dqn_pokemon_red"
    """name of the run folder, no path separators (a second run needs another; None: <env>__<exp>__<seed>__<time>)"""
    env_id: str = "dqn/PokemonRed-v0"
    """the env: Pokemon Red on PyBoy, registered by dqn_core.envs.pokemon (the only one this file plays)"""
    rom: str | None = None
    """path to your own Pokemon Red ROM (.gb); required"""
    state: str | None = None
    """PyBoy save state every episode starts from, e.g. past the title menu (None: power-on)"""
    hold_frames: within(int, 1) = 8
    """frames each button press is held (and at most --action-frames)"""
    action_frames: within(int, 1, 600) = 24
    """frames per agent step: the press, then the release for the rest of them and one more"""
    start_button: bool = False
    """add Start (the menu) to the actions: D-pad, A and B otherwise"""
    max_episode_steps: within(int, 1) = 2048
    """agent steps after which an episode is truncated"""
    start_jitter: within(int, 0) = 16
    """idle frames before an episode's first step, drawn in [0, this]: the game's RNG differs per episode"""
    reward_position: within(float, 0) = 1.0
    """reward for each (map, x, y) first reached in the episode"""
    reward_map: within(float, 0) = 5.0
    """reward for each map first entered in the episode"""
    reward_event: within(float, 0) = 2.0
    """reward per story event flag set beyond the most seen in the episode"""
    reward_badge: within(float, 0) = 20.0
    """reward per new badge"""
    penalty_revisit: within(float, 0) = 0.05
    """penalty on each step onto a tile already visited more than --revisit-limit times (loops)"""
    revisit_limit: within(int, 1) = 20
    """visits of one tile in an episode before --penalty-revisit applies"""
    penalty_stuck: within(float, 0) = 0.1
    """penalty on each step once the position has not changed for --stuck-steps steps (walls, menus)"""
    stuck_steps: within(int, 1) = 30
    """steps without a change of position before --penalty-stuck applies"""
    frame_stack: within(int, 1, 64) = 4
    """frames per observation"""
    total_timesteps: within(int, 1) = 500_000
    """agent steps to train for"""
    learning_rate: within(float, 0, above=True) = 1e-4
    """Adam learning rate"""
    buffer_size: within(int, 1) = 100_000
    """replay buffer capacity in transitions (each frame is stored once: ~7.1 KB per transition)"""
    gamma: within(float, 0, 1) = 0.99
    """discount factor"""
    n_step: within(int, 1, 100) = 3
    """steps of reward summed before bootstrapping (1: plain DQN): sparse rewards reach earlier steps sooner"""
    target_network_frequency: within(int, 1) = 2000
    """steps between copies of the online network into the target network"""
    batch_size: within(int, 1) = 32
    """transitions per gradient step (and at most --buffer-size)"""
    exploration_initial_eps: within(float, 0, 1) = 1.0
    """epsilon at the start of training"""
    exploration_final_eps: within(float, 0, 1) = 0.05
    """epsilon after the exploration phase"""
    exploration_fraction: within(float, 0, 1) = 0.2
    """fraction of total_timesteps over which epsilon decays linearly to its final value"""
    learning_starts: within(int, 0) = 20_000
    """steps of random play before the first gradient step (at least --batch-size)"""
    train_frequency: within(int, 1) = 4
    """env steps between gradient steps"""
    loss: Literal["mse", "huber"] = "huber"
    """TD loss: Huber (smooth L1, as SB3) or mean squared error"""
    bf16: bool = False
    """compute the TD update under bfloat16 autocast (faster on CPUs with AMX and on recent GPUs)"""
    max_grad_norm: within(float, 0) = 10.0
    """clip the gradient's global norm to this (0 turns clipping off)"""
    eval_freq: within(int, 0) = 50_000
    """evaluate (and draw the exploration maps) every this many steps (0: only at the end)"""
    eval_episodes: within(int, 1) = 3
    """episodes of --max-episode-steps steps per evaluation"""
    eval_epsilon: within(float, 0, 1) = 0.0
    """epsilon of the evaluation policy (0: greedy)"""
    eval_max_steps: within(int, 1) = 100_000
    """step cap of one evaluation episode (--max-episode-steps ends one first)"""
    checkpoint_freq: within(int, 0) = 50_000
    """write a resumable checkpoint (the emulator's state included) every this many steps (0: never)"""
    save_buffer: bool = False
    """put the replay buffer into the checkpoints (exact resume; without it a resume refills the buffer)"""
    resume: str | None = None
    """checkpoint to continue from; flags not given default to the values saved in it"""


if __name__ == "__main__":
    args = parse_args(Args)
    device = pick_device(args.device, bf16=args.bf16)
    seed_everything(args.seed, args.torch_deterministic)
    rng = np.random.default_rng(args.seed)

    def make_env(seed: int):  # the button timing, the episode limit and the reward terms from the flags above
        return make_pokemon_env(args.rom, args.state, seed, frame_stack=args.frame_stack, **env_settings(vars(args)))

    env, eval_env = make_env(args.seed), make_env(args.seed + 10_000)
    n_actions = int(env.action_space.n)

    q_network = for_speed(NatureCNN(n_actions, in_channels=args.frame_stack), device)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, fused=fused_adam(device))
    target_network = copy.deepcopy(q_network).requires_grad_(False)  # targets never get gradients

    rb = FrameReplayBuffer(args.buffer_size, frame_shape=SCREEN, stack=args.frame_stack, gamma=args.gamma,
                           n_step=args.n_step, device=device, seed=args.seed)

    def exploration_maps(step: int, run_dir: Path) -> None:
        # the tiles this evaluation's greedy games visited, and those training visited since the last evaluation
        write_exploration_map(eval_env, run_dir / "exploration" / f"eval_{step}.png")
        write_exploration_map(env, run_dir / "exploration" / f"train_{step}.png")

    # What a checkpoint holds; a variant with more state (a schedule, a priority tree) adds one entry.
    checkpoint_parts = {"q_network": q_network, "target_network": target_network, "optimizer": optimizer,
                        "rng": rng, "env": env, "buffer": rb}
    experiment = Experiment(args, ALGO, checkpoint_parts, eval_env, device, after_eval=exploration_maps)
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

        # step and store; the game never terminates, the step limit truncates (so it always bootstraps)
        next_obs, reward, terminated, truncated, info = env.step(action)
        rb.add(obs, next_obs, action, reward, terminated, truncated)
        experiment.log_episode(global_step, info)  # info["episode"] carries unique_positions and each reward term
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()

        # train: one n-step TD step every train_frequency env steps (data.discounts holds gamma^n)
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

        # log, evaluate (and draw the exploration maps), checkpoint
        experiment.after_step(global_step + 1, obs, epsilon)
    experiment.finish()
    env.close()
    eval_env.close()
