"""What many test modules share: one torch thread, and the tiny runs of every training file, made once per session."""

from __future__ import annotations

import contextlib
import io
import subprocess
import traceback

import pytest
import torch

from tests.helpers import TINY, run_in_process

# One torch thread: the suite's tensors are small, and with two threads on a busy 2-core machine each small op
# waits for the other thread (nn.LSTM over 4 x 12 steps, at load average 3: ~90 ms with two threads, ~0.2 ms with
# one). The subprocesses (tests/helpers.py ``run``) keep torch's default.
torch.set_num_threads(1)  # from the start: module and session fixtures are made outside the autouse fixture below
# (tests/fixtures/make_old_networks.py and make_update_reference.py record their references with one thread too)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _no_denormal_flush_after_a_test():
    """parse_args flushes denormals for the training files; the next test starts without it again."""
    yield
    torch.set_flush_denormal(False)


class TinyRuns:
    """Each training file of ``TINY`` run once, in this process, as ``python algos/<file>.py <tiny flags>
    --save-buffer --torch-deterministic --device cpu`` would, into ``folder/<file>/``; made when a test first asks
    for a file. ``result(algo)`` holds its exit code (0, or 1 with the traceback as stderr) and its stdout."""

    def __init__(self, folder):
        self.folder, self.results = folder, {}

    def result(self, algo: str) -> subprocess.CompletedProcess:
        if algo not in self.results:
            shown, code, error = io.StringIO(), 0, ""
            try:
                with contextlib.redirect_stdout(shown):
                    run_in_process(f"algos/{algo}.py", *TINY[algo], "--save-buffer", "--torch-deterministic",
                                   "--device", "cpu", "--output-dir", str(self.folder), "--run-name", algo)
            except Exception:  # the test that asked for it reports it
                code, error = 1, traceback.format_exc()
            self.results[algo] = subprocess.CompletedProcess([algo], code, shown.getvalue(), error)
        return self.results[algo]

    def run_dir(self, algo: str):
        assert self.result(algo).returncode == 0, self.result(algo).stderr[-3000:]
        return self.folder / algo


@pytest.fixture(scope="session")
def tiny_runs(tmp_path_factory) -> TinyRuns:
    return TinyRuns(tmp_path_factory.mktemp("tiny_runs"))
