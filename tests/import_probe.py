"""Which modules loading some files or modules brings in, each probe from the same state of a fresh interpreter.

``python -m tests.import_probe SPEC`` from the repository root, SPEC a JSON list of probes ``[[names to load],
[modules to look for]]`` (a name ending in ``.py`` is a file, loaded as module ``m``; any other a module, found on
the path with algos/ and scripts/ first): prints a JSON list with, per probe, the modules looked for that are in
``sys.modules`` afterwards, or the traceback of a load that failed. The interpreter imports ``BASE`` once (torch
with it); each probe runs in a fork of it, so no probe sees what another loaded.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import sys
import traceback

BASE = ("dqn_core.envs", "dqn_core.evaluation", "dqn_core.experiment", "dqn_core.replay.buffers", "dqn_core.run")


def load(name: str) -> None:
    if name.endswith(".py"):
        spec = importlib.util.spec_from_file_location("m", name)
        module = sys.modules["m"] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    else:
        importlib.import_module(name)


def probe(names: list[str], looked_for: list[str]) -> list[str] | str:
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the copy: load, answer through the pipe, exit without running anything of the parent's
        os.close(read)
        try:
            for name in names:
                load(name)
            answer: list[str] | str = [m for m in looked_for if m in sys.modules]
        except BaseException:
            answer = traceback.format_exc()
        with os.fdopen(write, "w") as out:
            json.dump(answer, out)
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as answer:
        result = json.load(answer)
    os.waitpid(pid, 0)
    return result


if __name__ == "__main__":
    sys.path[:0] = ["algos", "scripts"]
    for base in BASE:
        importlib.import_module(base)
    print(json.dumps([probe(names, looked_for) for names, looked_for in json.loads(sys.argv[1])]))
