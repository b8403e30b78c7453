"""CPU time of one DRQN update and one action: torch's LSTM (``RecurrentQNetwork``) against a loop over an LSTMCell.

    python experiments/lstm_update.py              # --rounds N (default 8)

The update is drqn_cartpole.py's on POPGym's RepeatFirstEasy shapes: 16 windows of 52 steps (a
whole episode) of 4-number observations, an MLP encoder of 64 units, an LSTM of 64; the target
network over the window, the online network over it, Huber loss, backward, gradient clip at 10,
Adam. The loop version is the network as it was before (one ``nn.LSTMCell`` call per step, with
the same weights). The action is one step of one sequence. Times are process CPU time, not wall
time, so that other processes on the machine (a running sweep) do not count; each case warms up
3 times, then the cases take turns, ``--rounds`` rounds of 10 updates and 200 actions; the median
over the rounds is reported. One torch thread. Writes ``experiments/results/lstm_update.json``.
"""

from __future__ import annotations

import copy
import json
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from classic_control import machine  # noqa: E402

from dqn_core.networks import RecurrentQNetwork  # noqa: E402
from dqn_core.run import clip_grad_norm  # noqa: E402

WINDOWS, STEPS, OBS, ACTIONS, UNITS = 16, 52, 4, 4, 64


class CellLoop(torch.nn.Module):
    """The same network stepping an ``nn.LSTMCell`` in Python, one call per step."""

    def __init__(self, net: RecurrentQNetwork):
        super().__init__()
        self.encoder, self.head = net.encoder, net.head
        self.cell = torch.nn.LSTMCell(UNITS, UNITS)
        self.cell.load_state_dict({k: getattr(net.lstm, f"{k}_l0") for k in ("weight_ih", "weight_hh", "bias_ih",
                                                                               "bias_hh")})

    def sequence(self, obs, state=None, resets=None):
        features = self.encoder(obs.flatten(0, 1).float()).view(obs.shape[0], obs.shape[1], -1)
        h, c = state if state is not None else (torch.zeros(obs.shape[0], UNITS), torch.zeros(obs.shape[0], UNITS))
        outputs = []
        for t in range(obs.shape[1]):
            if resets is not None:
                keep = (1.0 - resets[:, t]).unsqueeze(1)
                h, c = h * keep, c * keep
            h, c = self.cell(features[:, t], (h, c))
            outputs.append(h)
        return self.head(torch.stack(outputs, dim=1)), (h, c)

    def step(self, obs, state=None):
        q, state = self.sequence(obs.unsqueeze(1), state)
        return q[:, 0], state


def case(net: torch.nn.Module):
    target = copy.deepcopy(net).requires_grad_(False)
    optimizer = torch.optim.Adam(net.parameters(), lr=2.5e-4)
    obs = torch.rand(WINDOWS, STEPS + 1, OBS)
    resets = torch.zeros(WINDOWS, STEPS + 1)
    resets[:, 0] = 1
    actions = torch.randint(ACTIONS, (WINDOWS, STEPS))

    def update():
        with torch.no_grad():
            best = target.sequence(obs, resets=resets)[0][:, 1:].max(2).values
        q = net.sequence(obs[:, :-1], resets=resets[:, :-1])[0].gather(2, actions.unsqueeze(2)).squeeze(2)
        loss = torch.nn.functional.smooth_l1_loss(q, 0.99 * best)
        optimizer.zero_grad()
        loss.backward()
        clip_grad_norm(net.parameters(), 10.0)
        optimizer.step()

    one = torch.rand(1, OBS)
    state = {"value": None}

    def act():
        with torch.no_grad():
            q, state["value"] = net.step(one, state["value"])
            int(q.argmax())

    return update, act


def cpu_ms(fn, n: int) -> float:
    start = time.process_time()
    for _ in range(n):
        fn()
    return (time.process_time() - start) / n * 1e3


def main() -> None:
    rounds = int(sys.argv[sys.argv.index("--rounds") + 1]) if "--rounds" in sys.argv else 8
    torch.set_num_threads(1)
    torch.manual_seed(0)
    lstm = RecurrentQNetwork(ACTIONS, (OBS,), hidden=(UNITS,), lstm_size=UNITS)
    cases = {"torch LSTM (RecurrentQNetwork)": case(lstm),
             "Python loop over an LSTMCell": case(CellLoop(copy.deepcopy(lstm)))}
    for update, act in cases.values():
        for _ in range(3):
            update()
            act()
    times: dict[str, dict[str, list[float]]] = {name: {"update_ms": [], "act_ms": []} for name in cases}
    for _ in range(rounds):
        for name, (update, act) in cases.items():
            times[name]["update_ms"].append(cpu_ms(update, 10))
            times[name]["act_ms"].append(cpu_ms(act, 200))
    table = {name: {k: round(statistics.median(v), 3) for k, v in t.items()} for name, t in times.items()}
    for name, row in table.items():
        print(f"{name:34s} update {row['update_ms']:7.2f} ms   act {row['act_ms']:6.3f} ms (CPU time, median)")
    out = ROOT / "experiments" / "results" / "lstm_update.json"
    out.write_text(json.dumps({"command": "python " + " ".join(sys.argv), "machine": machine(), "rounds": rounds,
                               "shapes": {"windows": WINDOWS, "steps": STEPS, "obs": OBS, "units": UNITS},
                               "median_cpu_ms": table, "all_cpu_ms": times}, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
