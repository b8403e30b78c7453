"""DRQN (Hausknecht & Stone 2015) on MiniGrid: an LSTM remembers what the agent's 7x7 view no longer shows.

    python algos/drqn_minigrid.py                                 # MiniGrid-MemoryS7-v0
    python algos/drqn_minigrid.py --sequence-length 20 --burn-in 10

Needs the minigrid extra: pip install -e ".[minigrid]". algos/dqn_minigrid.py's loop with three
changes: the Q-network has a recurrent state, carried from step to step while acting (reset when an
episode starts, saved in checkpoints); the replay samples windows of consecutive steps instead of
single transitions; the loss runs the network over each window, after a burn-in that only warms up
the state (R2D2, Kapturowski et al. 2019). Evaluations report the success rate.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from dqn_core.envs.minigrid import make_minigrid_env
from dqn_core.experiment import Experiment
from dqn_core.networks import HiddenState, RecurrentQNetwork, for_speed
from dqn_core.replay.sequences import SequenceReplayBuffer
from dqn_core.run import bf16_autocast, clip_grad_norm, fused_adam, parse_args, pick_device, seed_everything, within
from dqn_core.schedules import linear_schedule
from dqn_core.td import dqn_loss, window_nstep_target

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
    hidden: tuple[int, ...] = (64,)
    """sizes of the MLP encoder's hidden layers (before the LSTM), each in [1, 4096]"""
    lstm_size: within(int, 1, 4096) = 64
    """units of the LSTM cell"""
    forget_bias: within(float, -10, 10) = 0.0
    """added to the LSTM's forget-gate bias at initialization (0: torch's init, a forget gate near 0.5 that halves the
    cell's content every step; 1: Keras's and TensorFlow's default, which keeps what the cell saw longer)"""
    sequence_length: within(int, 1, 1000) = 20
    """steps of each replayed window that are trained on"""
    burn_in: within(int, 0, 1000) = 10
    """steps before them that only warm up the recurrent state (0: start from zeros)"""
    n_step: within(int, 1, 100) = 1
    """rewards summed before bootstrapping, within each trained window (1: DRQN's 1-step target; R2D2 uses 5)"""
    stored_state: bool = False
    """start each window from the LSTM state acting held there (R2D2's stored state), not from zeros; it is zero
    at an episode's start either way"""
    episode_chunks: bool = False
    """replay each episode as chunks of --sequence-length steps from its start, drawn uniformly (R2D2's fixed
    sequences): every step is trained equally often, an episode's last one too; otherwise windows end at any step"""
    total_timesteps: within(int, 1) = 300_000
    """environment steps to train for"""
    learning_rate: within(float, 0, above=True) = 1e-4
    """Adam learning rate"""
    buffer_size: within(int, 1) = 100_000
    """replay capacity in observations (a step uses one, an episode's last observation one more)"""
    gamma: within(float, 0, 1) = 0.99
    """discount factor"""
    target_network_frequency: within(int, 1) = 1000
    """steps between copies of the online network into the target network"""
    batch_size: within(int, 1) = 16
    """windows per gradient step (each trains up to --sequence-length steps) (and at most --buffer-size)"""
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
        # one view per step: the LSTM remembers
        return make_minigrid_env(args.env_id, seed, n_actions=args.n_actions, view_size=args.view_size,
                                 one_hot=args.one_hot)

    env, eval_env = make_env(args.seed), make_env(args.seed + 10_000)
    obs_shape, n_actions = env.observation_space.shape, int(env.action_space.n)

    q_network = for_speed(RecurrentQNetwork(n_actions, obs_shape, hidden=args.hidden, lstm_size=args.lstm_size,
                                            forget_bias=args.forget_bias), device)
    optimizer = torch.optim.Adam(q_network.parameters(), lr=args.learning_rate, fused=fused_adam(device))
    target_network = copy.deepcopy(q_network).requires_grad_(False)  # targets never get gradients

    rb = SequenceReplayBuffer(args.buffer_size, obs_shape, np.uint8, length=args.sequence_length, burn_in=args.burn_in,
                              gamma=args.gamma, device=device, seed=args.seed,
                              state_size=args.lstm_size if args.stored_state else 0, chunks=args.episode_chunks)
    lstm_state = HiddenState(q_network)  # the LSTM state while acting: what the agent remembers of this episode

    # What a checkpoint holds; a variant with more state (a schedule, a priority tree) adds one entry.
    checkpoint_parts = {"q_network": q_network, "target_network": target_network, "optimizer": optimizer,
                        "rng": rng, "env": env, "buffer": rb, "lstm_state": lstm_state}
    experiment = Experiment(args, ALGO, checkpoint_parts, eval_env, device)
    # 0 or --resume's step; the episode in progress if the env was restored, else a new one; when learning starts
    start_step, obs, learning_starts = experiment.begin()
    if not experiment.env_restored:
        lstm_state.reset()  # a new episode starts from the zero LSTM state

    for global_step in range(start_step, args.total_timesteps):
        # act: epsilon-greedy on the online network; the LSTM state takes in every view, also before a random action
        epsilon = linear_schedule(args.exploration_initial_eps, args.exploration_final_eps,
                                  args.exploration_fraction * args.total_timesteps, global_step)
        state_before = lstm_state.value  # what the LSTM held before this view (the buffer keeps it for --stored-state)
        with torch.no_grad():
            q_values, lstm_state.value = q_network.step(torch.from_numpy(obs).to(device).unsqueeze(0), lstm_state.value)
        if rng.random() < epsilon:
            action = int(rng.integers(n_actions))
        else:
            action = int(q_values.argmax().item())

        # step and store; MiniGrid's step limit is a truncation, reaching an object a termination
        next_obs, reward, terminated, truncated, info = env.step(action)
        rb.add(obs, next_obs, action, reward, terminated, truncated, state=state_before)
        experiment.log_episode(global_step, info)  # info["episode"]["success"]: 1 if the right object was reached
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            lstm_state.reset()  # a new episode: nothing to remember yet

        # train: one TD step over a batch of windows every train_frequency env steps
        if global_step >= learning_starts:
            if global_step % args.train_frequency == 0:
                data = rb.sample(args.batch_size)  # obs (W, B + L + 1, ...); steps, masks (W, B + L); B = burn-in
                b = args.burn_in
                with bf16_autocast(device, args.bf16):
                    with torch.no_grad():  # the target is a fixed number: no gradient flows into it
                        # the target network runs over the whole window, its own burn-in included
                        next_q, _ = target_network.sequence(data.obs, resets=data.resets, reset_to=data.start_state)
                        next_q = next_q[:, b + 1:]
                        # n steps of reward, then max_a Q_target; the window's last steps bootstrap sooner
                        target = window_nstep_target(data.rewards[:, b:], data.discounts[:, b:],
                                                     next_q.max(dim=2).values, args.n_step).flatten()
                        # burn-in: the first b steps only warm up the online network's state
                        _, state = q_network.sequence(data.obs[:, :b], resets=data.resets[:, :b],
                                                      reset_to=data.start_state)
                    q = q_network.sequence(data.obs[:, b:-1], state, resets=data.resets[:, b:-1],
                                           reset_to=data.start_state)[0]
                    q_sa = q.gather(2, data.actions[:, b:].unsqueeze(2)).squeeze(2).flatten()
                    mask = data.mask[:, b:].flatten()  # 0 for the padding before an episode's first step
                    loss = dqn_loss(q_sa, target, args.loss, weights=mask / mask.mean())  # the mean over real steps
                optimizer.zero_grad()
                loss.backward()
                grad_norm = clip_grad_norm(q_network.parameters(), args.max_grad_norm)  # its norm before, or None
                optimizer.step()
                experiment.log_train(loss, q_sa[mask > 0], grad_norm)

            # sync target: a hard copy every target_network_frequency steps
            if global_step % args.target_network_frequency == 0:
                target_network.load_state_dict(q_network.state_dict())

        # log, evaluate, checkpoint
        experiment.after_step(global_step + 1, obs, epsilon)
    experiment.finish()
    env.close()
    eval_env.close()
