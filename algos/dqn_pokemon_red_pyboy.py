"""The source document's name for algos/dqn_pokemon_red.py: the same file, flags and checkpoints.

    python algos/dqn_pokemon_red_pyboy.py --rom /path/to/PokemonRed.gb --state /path/to/start.state \
        --total-timesteps 500000 --learning-starts 20000
"""

import runpy
from pathlib import Path

if __name__ == "__main__":
    runpy.run_path(str(Path(__file__).with_name("dqn_pokemon_red.py")), run_name="__main__")
