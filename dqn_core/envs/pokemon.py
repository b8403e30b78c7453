"""Pokemon Red on the PyBoy emulator as a gymnasium env: screen, RAM, shaped rewards, exploration maps.

No ROM ships with dqn and none is downloaded: users bring their own legally obtained Pokemon Red.

- ``check_rom(path)``: the ROM's bytes, or one ``UsageError`` line: no file, an unreadable one, one
  that is not a Game Boy ROM (its header checksum is wrong), or one whose title is not
  ``POKEMON RED`` (the line reports the file's SHA-1 next to the known one of Pokemon Red).
- ``PokemonRedEnv(rom, state=None, ...)`` (registered as ``dqn/PokemonRed-v0``): PyBoy headless
  (``window="null"``, unlimited speed, no sound, cartridge RAM in memory: nothing is written next
  to the ROM). Actions are ``Discrete`` Game Boy buttons: the D-pad, A, B, and with
  ``start_button`` also Start. A step holds the button for ``hold_frames`` frames, then releases
  it for ``action_frames - hold_frames + 1`` (at least one released frame, so that the same button
  twice is two presses). The observation is the screen as 84x84 grayscale
  uint8 (stacked by ``FrameStack`` above it). RAM gives the player's x (0xD362), y (0xD361) and map
  (0xD35E), the badges (0xD356) and the event flags (0xD747 to 0xD886), Pokemon Red's addresses.
  Every episode starts from ``state`` (a PyBoy save state: ``PyBoy.save_state``), or from power-on
  without one, after 0 to ``start_jitter`` idle frames (the game's RNG advances every frame, so
  seeded episodes differ); it never terminates and truncates after ``max_steps`` steps.
- Rewards, each term with its weight (0 turns it off), all counted within the episode:
  ``reward_position`` for each new (map, x, y), ``reward_map`` for each new map, ``reward_event``
  for each event flag set beyond the most seen so far, ``reward_badge`` per new badge;
  ``penalty_revisit`` on each step on a tile visited more than ``revisit_limit`` times (a loop),
  ``penalty_stuck`` on each step once the position has not changed for ``stuck_steps`` steps (a
  wall, a menu, a dialog). The episode's last info carries ``episode_extras``: ``unique_positions``,
  ``maps_visited``, ``events``, ``badges``, ``stuck_steps`` and each term's sum (``reward_<term>``);
  ``EpisodeStats`` puts them in ``info["episode"]``, and the training files log them.
- ``coverage``: visits per map as 256x256 counts ``[y, x]`` over every episode since
  ``clear_coverage()``; ``exploration_map(coverage)`` draws them, one panel per map, as an RGB image.
- ``capture_state()`` / ``restore_state(state)``: the emulator and every counter, for exact resume
  (``dqn_core.env_state`` uses them).
- ``make_pokemon_env(rom, state=None, seed=None, *, frame_stack=4, render_mode=None, **env_kwargs)``:
  ``PokemonRedEnv -> EpisodeStats -> FrameStack``. ``env_settings(args)`` picks the env's keyword
  arguments out of a training file's args (``max_episode_steps`` is the env's ``max_steps``);
  ``model_env`` rebuilds a trained model's env from them (``dqn_core.experiment.env_for_model``).
  ``check_flags(args)``: ``--hold-frames`` longer than ``--action-frames`` is one line before the ROM
  is loaded (``dqn_core.run.check_args``).

``pyboy`` is the optional extra ``.[pyboy]``; without it, the env is one error line naming it.
"""

from __future__ import annotations

import hashlib
import io
import warnings
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dqn_core.envs import Family
from dqn_core.envs.common import EpisodeStats, FrameStack, Info, seed_spaces
from dqn_core.errors import UsageError

MISSING = 'PyBoy is not installed; install it with: pip install -e ".[pyboy]"'
TITLE = "POKEMON RED"
RED_SHA1 = "ea9bcae617fdf159b045185467ae58b2e4a48b9a"  # Pokemon Red (USA, Europe)
X_ADDR, Y_ADDR, MAP_ADDR, BADGES_ADDR = 0xD362, 0xD361, 0xD35E, 0xD356
EVENTS = range(0xD747, 0xD887)  # 320 bytes of story flags
BUTTONS = ("down", "left", "right", "up", "a", "b")
TERMS = ("position", "map", "event", "badge", "revisit", "stuck")
ENV_ID = "dqn/PokemonRed-v0"
SCREEN = (84, 84)
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.int64)


def _pyboy():
    try:
        with warnings.catch_warnings():  # pysdl2 announces its bundled SDL2 on import; headless, we use none
            warnings.simplefilter("ignore", UserWarning)
            from pyboy import PyBoy
    except ImportError:
        raise UsageError(MISSING) from None
    return PyBoy


def check_rom(path: str | None) -> bytes:
    """The ROM's bytes if ``path`` is a Game Boy ROM titled POKEMON RED; else one UsageError line."""
    if not path:
        raise UsageError("--rom is required: the path to your own Pokemon Red ROM (.gb); dqn ships none")
    file = Path(path).expanduser()
    if not file.is_file():
        raise UsageError(f"--rom {path}: no such file")
    try:
        rom = file.read_bytes()
    except OSError as err:
        raise UsageError(f"--rom {path} cannot be read ({err.strerror})") from None
    checksum = 0
    for byte in rom[0x134:0x14D]:
        checksum = (checksum - byte - 1) & 0xFF
    if len(rom) < 0x8000 or rom[0x14D] != checksum:
        raise UsageError(f"--rom {path} is not a Game Boy ROM (its header checksum is wrong)")
    title = rom[0x134:0x144].split(b"\0")[0].decode("ascii", "replace").strip()
    if title != TITLE:
        sha1 = hashlib.sha1(rom).hexdigest()
        raise UsageError(f"--rom {path} is titled {title!r}, not {TITLE!r}; its SHA-1 is {sha1}, compare it with "
                         f"Pokemon Red (USA, Europe): {RED_SHA1}")
    return rom


class PokemonRedEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, rom: str | None = None, state: str | None = None, *, hold_frames: int = 8,
                 action_frames: int = 24, start_button: bool = False, max_steps: int = 2048, start_jitter: int = 16,
                 reward_position: float = 1.0, reward_map: float = 5.0, reward_event: float = 2.0,
                 reward_badge: float = 20.0, penalty_revisit: float = 0.05, revisit_limit: int = 20,
                 penalty_stuck: float = 0.1, stuck_steps: int = 30, render_mode: str | None = None) -> None:
        if not 1 <= hold_frames <= action_frames:
            raise UsageError(f"--hold-frames must be in [1, --action-frames {action_frames}], got {hold_frames}")
        rom_bytes = check_rom(rom)
        PyBoy = _pyboy()
        self._pyboy = PyBoy(io.BytesIO(rom_bytes), window="null", sound_emulated=False, ram_file=io.BytesIO(),
                            log_level="ERROR")
        self._pyboy.set_emulation_speed(0)
        if state:
            try:
                start = Path(state).expanduser().read_bytes()
                self._pyboy.load_state(io.BytesIO(start))
            except OSError as err:
                raise UsageError(f"--state {state} cannot be read ({err.strerror})") from None
            except Exception:  # PyBoy raises several kinds for a file that is not its save state
                raise UsageError(f"--state {state} is not a PyBoy save state of this ROM (make one with "
                                 "PyBoy.save_state)") from None
        else:
            buffer = io.BytesIO()
            self._pyboy.save_state(buffer)
            start = buffer.getvalue()
        self._start = start
        self.buttons = BUTTONS + (("start",) if start_button else ())
        self.action_space = spaces.Discrete(len(self.buttons))
        self.observation_space = spaces.Box(0, 255, SCREEN, dtype=np.uint8)
        self.render_mode = render_mode
        self.hold_frames, self.action_frames, self.max_steps = hold_frames, action_frames, max_steps
        self.start_jitter = start_jitter
        self.weights = {"position": reward_position, "map": reward_map, "event": reward_event,
                        "badge": reward_badge, "revisit": -penalty_revisit, "stuck": -penalty_stuck}
        self.revisit_limit, self.stuck_limit = revisit_limit, stuck_steps
        self.coverage: dict[int, np.ndarray] = {}
        self._new_episode_counters()

    # -- RAM ------------------------------------------------------------------------------------
    def position(self) -> tuple[int, int, int]:
        """(map, x, y) from RAM."""
        memory = self._pyboy.memory
        return int(memory[MAP_ADDR]), int(memory[X_ADDR]), int(memory[Y_ADDR])

    def events(self) -> int:
        """How many event flags are set."""
        flags = np.array(self._pyboy.memory[EVENTS.start:EVENTS.stop], dtype=np.uint8)
        return int(_POPCOUNT[flags].sum())

    def badges(self) -> int:
        return int(_POPCOUNT[self._pyboy.memory[BADGES_ADDR]])

    # -- gymnasium ------------------------------------------------------------------------------
    def _new_episode_counters(self) -> None:
        self.visits: dict[tuple[int, int, int], int] = {}
        self.maps: set[int] = set()
        self.term_sums = dict.fromkeys(TERMS, 0.0)
        self.steps = self.still = self.stuck_total = 0
        self.best_events = self.best_badges = 0
        self.last_position = (-1, -1, -1)

    def _screen(self) -> np.ndarray:
        gray = cv2.cvtColor(self._pyboy.screen.ndarray, cv2.COLOR_RGBA2GRAY)
        return cv2.resize(gray, SCREEN[::-1], interpolation=cv2.INTER_AREA)

    def _visit(self, position: tuple[int, int, int]) -> int:
        count = self.visits.get(position, 0) + 1
        self.visits[position] = count
        self.maps.add(position[0])
        grid = self.coverage.setdefault(position[0], np.zeros((256, 256), dtype=np.int64))
        grid[position[2], position[1]] += 1
        return count

    def reset(self, *, seed: int | None = None, options: Info | None = None) -> tuple[np.ndarray, Info]:
        super().reset(seed=seed)
        self._pyboy.load_state(io.BytesIO(self._start))
        jitter = int(self.np_random.integers(self.start_jitter + 1)) if self.start_jitter > 0 else 0
        self._pyboy.tick(jitter + 1, True)
        self._new_episode_counters()
        self.last_position = self.position()
        self._visit(self.last_position)
        self.best_events, self.best_badges = self.events(), self.badges()
        return self._screen(), {"position": self.last_position}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, Info]:
        button = self.buttons[int(action)]
        self._pyboy.button_press(button)
        self._pyboy.tick(self.hold_frames, False)
        self._pyboy.button_release(button)
        self._pyboy.tick(self.action_frames - self.hold_frames + 1, True)  # +1: the release lands on a frame
        self.steps += 1
        position = self.position()
        new_map = position[0] not in self.maps
        visits = self._visit(position)
        self.still = self.still + 1 if position == self.last_position else 0
        self.last_position = position
        events, badges = self.events(), self.badges()
        terms = {"position": float(visits == 1), "map": float(new_map),
                 "event": float(max(0, events - self.best_events)), "badge": float(max(0, badges - self.best_badges)),
                 "revisit": float(visits > self.revisit_limit), "stuck": float(self.still >= self.stuck_limit)}
        self.best_events, self.best_badges = max(events, self.best_events), max(badges, self.best_badges)
        self.stuck_total += int(terms["stuck"])
        reward = 0.0
        for term, count in terms.items():
            value = self.weights[term] * count
            self.term_sums[term] += value
            reward += value
        truncated = self.steps >= self.max_steps
        info: Info = {"position": position, "unique_positions": len(self.visits)}
        if truncated:
            info["episode_extras"] = {
                "unique_positions": len(self.visits), "maps_visited": len(self.maps), "events": self.best_events,
                "badges": self.best_badges, "stuck_steps": self.stuck_total,
                **{f"reward_{term}": value for term, value in self.term_sums.items()}}
        return self._screen(), reward, False, truncated, info

    def render(self) -> np.ndarray:
        """The full 160x144 color screen, for GIFs."""
        return np.ascontiguousarray(self._pyboy.screen.ndarray[:, :, :3])

    def close(self) -> None:
        if getattr(self, "_pyboy", None) is not None:
            self._pyboy.stop(save=False)
            self._pyboy = None

    # -- exploration maps and exact resume ------------------------------------------------------
    def clear_coverage(self) -> None:
        self.coverage = {}

    def capture_state(self) -> dict[str, Any]:
        emulator = io.BytesIO()
        self._pyboy.save_state(emulator)
        keys = np.array(list(self.visits), dtype=np.int64).reshape(-1, 3)
        return {"emulator": np.frombuffer(emulator.getvalue(), dtype=np.uint8).copy(),
                "visit_keys": keys, "visit_counts": np.array(list(self.visits.values()), dtype=np.int64),
                "maps": np.array(sorted(self.maps), dtype=np.int64), "term_sums": dict(self.term_sums),
                "counters": np.array([self.steps, self.still, self.stuck_total, self.best_events, self.best_badges,
                                      *self.last_position], dtype=np.int64),
                "coverage_maps": np.array(list(self.coverage), dtype=np.int64),
                "coverage": np.stack(list(self.coverage.values())) if self.coverage else np.zeros((0, 256, 256))}

    def restore_state(self, state: dict[str, Any]) -> None:
        self._pyboy.load_state(io.BytesIO(np.asarray(state["emulator"], dtype=np.uint8).tobytes()))
        keys, counts = np.asarray(state["visit_keys"]), np.asarray(state["visit_counts"])
        self.visits = {tuple(int(v) for v in key): int(c) for key, c in zip(keys, counts, strict=True)}
        self.maps = {int(m) for m in np.asarray(state["maps"])}
        self.term_sums = {term: float(state["term_sums"][term]) for term in TERMS}
        counters = [int(v) for v in np.asarray(state["counters"])]
        self.steps, self.still, self.stuck_total, self.best_events, self.best_badges = counters[:5]
        self.last_position = tuple(counters[5:])
        grids = np.asarray(state["coverage"], dtype=np.int64)
        self.coverage = {int(m): grids[i].copy() for i, m in enumerate(np.asarray(state["coverage_maps"]))}


def _side_by_side(panels: list[np.ndarray]) -> np.ndarray:
    height = max(p.shape[0] for p in panels)
    padded = [np.pad(p, ((0, height - p.shape[0]), (0, 4), (0, 0)), constant_values=40) for p in panels]
    return np.hstack(padded)


def exploration_map(coverage: dict[int, np.ndarray], tile: int = 8, max_width: int = 1200) -> np.ndarray:
    """One panel per visited map (its visited area, brighter = more visits, black = never), side by side."""
    panels = []
    for map_id in sorted(coverage):
        grid = coverage[map_id]
        ys, xs = np.nonzero(grid)
        if len(ys) == 0:
            continue
        crop = grid[ys.min():ys.max() + 1, xs.min():xs.max() + 1].astype(np.float64)
        level = np.where(crop > 0, 64 + 191 * np.log1p(crop) / np.log1p(crop.max()), 0).astype(np.uint8)
        image = cv2.applyColorMap(level, cv2.COLORMAP_VIRIDIS)
        image[crop == 0] = 0
        image = cv2.resize(image, (crop.shape[1] * tile, crop.shape[0] * tile), interpolation=cv2.INTER_NEAREST)
        label = np.zeros((14, max(image.shape[1], 60), 3), dtype=np.uint8)
        cv2.putText(label, f"map {map_id}", (1, 11), cv2.FONT_HERSHEY_PLAIN, 0.8, (255, 255, 255), 1)
        body = np.zeros((image.shape[0], label.shape[1], 3), dtype=np.uint8)
        body[:, :image.shape[1]] = image
        panels.append(np.vstack([label, body]))
    if not panels:
        return np.zeros((14, 60, 3), dtype=np.uint8)
    rows, row, width = [], [], 0
    for panel in panels:  # rows of panels at most `max_width` pixels wide
        if row and width + panel.shape[1] > max_width:
            rows.append(row)
            row, width = [], 0
        row.append(panel)
        width += panel.shape[1] + 4
    rows.append(row)
    strips = [_side_by_side(r) for r in rows]
    full = max(strip.shape[1] for strip in strips)
    grid = np.vstack([np.pad(s, ((0, 4), (0, full - s.shape[1]), (0, 0)), constant_values=40) for s in strips])
    return np.ascontiguousarray(grid[:, :, ::-1])  # OpenCV's BGR to RGB


def write_exploration_map(env: gym.Env, path: str | Path) -> Path:
    """The env's coverage since its last clear as a PNG at ``path``; the coverage then starts over."""
    import imageio.v3 as iio

    base = env.unwrapped
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, exploration_map(base.coverage))
    base.clear_coverage()
    return path


gym.register(ENV_ID, entry_point="dqn_core.envs.pokemon:PokemonRedEnv")


def make_pokemon_env(rom: str | None, state: str | None = None, seed: int | None = None, *, frame_stack: int = 4,
                     render_mode: str | None = None, **env_kwargs: Any) -> gym.Env:
    check_rom(rom)  # one line for a bad ROM or a missing pyboy, before gym.make wraps the error
    _pyboy()
    env: gym.Env = gym.make(ENV_ID, rom=rom, state=state, render_mode=render_mode, **env_kwargs)
    env = EpisodeStats(env)
    if frame_stack >= 1:
        env = FrameStack(env, k=frame_stack)
    seed_spaces(env, seed)
    return env


ENV_FLAGS = ("hold_frames", "action_frames", "start_button", "start_jitter", "reward_position", "reward_map",
             "reward_event", "reward_badge", "penalty_revisit", "revisit_limit", "penalty_stuck", "stuck_steps")


def env_settings(args: dict[str, Any]) -> dict[str, Any]:
    """``PokemonRedEnv``'s keyword arguments from a training file's args (a dict: ``vars(args)``)."""
    settings = {name: args[name] for name in ENV_FLAGS if name in args}
    if "max_episode_steps" in args:
        settings["max_steps"] = args["max_episode_steps"]
    return settings


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a model plays: its ROM, save state and settings, from the args it was trained with."""
    if env_id != ENV_ID:
        raise UsageError(f"the Pokemon Red models play {ENV_ID} only, got {env_id}")
    return make_pokemon_env(trained.get("rom"), trained.get("state"), seed, frame_stack=trained["frame_stack"],
                            render_mode=render_mode, **env_settings(trained))


def check_flags(args: dict[str, Any]) -> None:
    """A button held for at most the frames of one step (``dqn_core.run.check_args``)."""
    if "hold_frames" in args and "action_frames" in args and args["hold_frames"] > args["action_frames"]:
        raise UsageError(f"--hold-frames {args['hold_frames']} is longer than the step, --action-frames "
                         f"{args['action_frames']}; hold a button for at most the frames of one step")


FAMILY = Family("pokemon", model_env, ids=r"^dqn/PokemonRed", training_file="algos/dqn_pokemon_red.py",
                extra="pyboy", engine="pyboy", check_args=check_flags)
