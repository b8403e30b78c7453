"""A tiny Game Boy ROM, assembled here, that stands in for Pokemon Red in the tests (no commercial ROM).

``build_test_rom()`` returns 32 KiB: a valid cartridge header (title ``POKEMON RED``, ROM only,
header checksum right; the logo area is left blank, which PyBoy does not check) and a program that
keeps a player on a 20 x 18 grid of maps in the same WRAM bytes Pokemon Red uses:

- x at 0xD362, y at 0xD361, the map id at 0xD35E; badges at 0xD356; event flags from 0xD747.
- Each new press of a direction moves the player one tile (a held button moves it once), walls at
  the grid's edges, except the right edge: walking into it is a door to the next map (x back to 0).
- Reaching map 1 sets event flag 0 (bit 0 of 0xD747); reaching map 2 sets badge 0 (bit 0 of 0xD356).
- The screen is white with an 8x8 black sprite on the player's tile, so position is visible.

``rom_with(title=..., checksum_ok=...)`` gives broken variants for the error tests;
``write_test_game(folder)`` writes the ROM and a save state taken once the program has set the
player up (past the boot screen), and returns both paths.
"""

from __future__ import annotations

import io
from pathlib import Path

X, Y, MAP, BADGES, EVENTS = 0xD362, 0xD361, 0xD35E, 0xD356, 0xD747
WIDTH, HEIGHT = 20, 18
START_X, START_Y = 2, 2


def _lo_hi(value: int) -> list[int]:
    return [value & 0xFF, value >> 8]


def _assemble(program: list) -> bytes:
    """Items: ints (bytes), ("label", name), ("jr", opcode, name) for a relative jump, ("jp", name)."""
    labels, pc = {}, 0
    for item in program:
        if isinstance(item, tuple) and item[0] == "label":
            labels[item[1]] = pc
        elif isinstance(item, tuple):
            pc += 2 if item[0] == "jr" else 3
        else:
            pc += 1
    out, pc = bytearray(), 0
    for item in program:
        if isinstance(item, tuple) and item[0] == "label":
            continue
        if isinstance(item, tuple) and item[0] == "jr":
            offset = labels[item[2]] - (pc + 2)
            assert -128 <= offset <= 127, item
            out += bytes([item[1], offset & 0xFF])
            pc += 2
        elif isinstance(item, tuple):  # jp: absolute, the code starts at 0x150
            out += bytes([0xC3, *_lo_hi(0x150 + labels[item[1]])])
            pc += 3
        else:
            out.append(item)
            pc += 1
    return bytes(out)


JR, JR_Z, JR_NZ, JR_C = 0x18, 0x28, 0x20, 0x38


def _wait_vblank(name: str, leave: bool = False) -> list:
    """Spin until LY == 144 (or, with ``leave``, until it is no longer 144)."""
    return [("label", name), 0xF0, 0x44, 0xFE, 0x90, ("jr", JR_Z if leave else JR_NZ, name)]


def _fill(address: int, count: int, value: int, name: str) -> list:
    return [0x21, *_lo_hi(address), 0x01, *_lo_hi(count), ("label", name),
            0x3E, value, 0x22, 0x0B, 0x78, 0xB1, ("jr", JR_NZ, name)]  # ld a,v; ld (hl+),a; dec bc; until bc == 0


def _store_a(address: int) -> list:
    return [0xEA, *_lo_hi(address)]


def _load_a(address: int) -> list:
    return [0xFA, *_lo_hi(address)]


def _program() -> list:
    code = [0xF3, 0x31, *_lo_hi(0xDFF0)]  # di; ld sp, 0xDFF0
    code += _wait_vblank("boot") + [0xAF, 0xE0, 0x40]  # LCD off (VRAM is free to write)
    code += _fill(0x8000, 16, 0x00, "tile0") + _fill(0x8010, 16, 0xFF, "tile1")  # tile 0 white, tile 1 black
    code += _fill(0x9800, 0x400, 0x00, "bgmap") + _fill(0xFE00, 0xA0, 0x00, "oam")
    code += [0x3E, 0xE4, 0xE0, 0x47, 0xE0, 0x48]  # palettes BGP, OBP0
    code += [0x3E, START_X, *_store_a(X), 0x3E, START_Y, *_store_a(Y), 0xAF, *_store_a(MAP), *_store_a(BADGES),
             *_store_a(EVENTS), 0x0E, 0x00]  # c: the d-pad as read last frame
    code += [0x3E, 0x93, 0xE0, 0x40]  # LCD on: background, sprites, tiles at 0x8000
    code += [("label", "main")] + _wait_vblank("frame")
    # d = buttons pressed this frame and not the last (bit 0 right, 1 left, 2 up, 3 down)
    code += [0x3E, 0x20, 0xE0, 0x00, 0xF0, 0x00, 0xF0, 0x00, 0x2F, 0xE6, 0x0F, 0x47, 0x79, 0x2F, 0xA0, 0x57, 0x48]
    code += [0xCB, 0x42, ("jr", JR_Z, "no_right"), *_load_a(X), 0xFE, WIDTH - 1, ("jr", JR_NZ, "step_right"),
             0xAF, *_store_a(X), 0x21, *_lo_hi(MAP), 0x34, ("jr", JR, "no_right"),  # the door: next map
             ("label", "step_right"), 0x3C, *_store_a(X), ("label", "no_right")]
    code += [0xCB, 0x4A, ("jr", JR_Z, "no_left"), *_load_a(X), 0xB7, ("jr", JR_Z, "no_left"), 0x3D, *_store_a(X),
             ("label", "no_left")]
    code += [0xCB, 0x52, ("jr", JR_Z, "no_up"), *_load_a(Y), 0xB7, ("jr", JR_Z, "no_up"), 0x3D, *_store_a(Y),
             ("label", "no_up")]
    code += [0xCB, 0x5A, ("jr", JR_Z, "no_down"), *_load_a(Y), 0xFE, HEIGHT - 1, ("jr", JR_Z, "no_down"), 0x3C,
             *_store_a(Y), ("label", "no_down")]
    code += [*_load_a(MAP), 0xFE, 1, ("jr", JR_C, "no_event"), 0x21, *_lo_hi(EVENTS), 0xCB, 0xC6,  # set 0,(hl)
             ("label", "no_event"), *_load_a(MAP), 0xFE, 2, ("jr", JR_C, "no_badge"), 0x21, *_lo_hi(BADGES),
             0xCB, 0xC6, ("label", "no_badge")]
    # the sprite on the player's tile: y*8+16, x*8+8, tile 1
    code += [*_load_a(Y), 0x87, 0x87, 0x87, 0xC6, 16, *_store_a(0xFE00), *_load_a(X), 0x87, 0x87, 0x87, 0xC6, 8,
             *_store_a(0xFE01), 0x3E, 1, *_store_a(0xFE02)]
    code += _wait_vblank("frame_end", leave=True) + [("jp", "main")]
    return code


def header_checksum(rom: bytes | bytearray) -> int:
    value = 0
    for byte in rom[0x134:0x14D]:
        value = (value - byte - 1) & 0xFF
    return value


def rom_with(title: str = "POKEMON RED", checksum_ok: bool = True) -> bytes:
    rom = bytearray(0x8000)
    rom[0x100:0x104] = bytes([0x00, 0xC3, 0x50, 0x01])  # nop; jp 0x150
    rom[0x134:0x134 + len(title)] = title.encode("ascii")
    rom[0x147:0x14A] = bytes([0x00, 0x00, 0x00])  # ROM only, 32 KiB, no cartridge RAM
    rom[0x14D] = header_checksum(rom) ^ (0 if checksum_ok else 0xFF)
    code = _assemble(_program())
    rom[0x150:0x150 + len(code)] = code
    return bytes(rom)


def build_test_rom() -> bytes:
    return rom_with()


def write_test_game(folder: str | Path) -> tuple[Path, Path]:
    from pyboy import PyBoy

    folder = Path(folder)
    rom, state = folder / "red.gb", folder / "start.state"
    rom.write_bytes(build_test_rom())
    pyboy = PyBoy(io.BytesIO(build_test_rom()), window="null", sound_emulated=False, ram_file=io.BytesIO())
    pyboy.tick(200, True)
    with state.open("wb") as f:
        pyboy.save_state(f)
    pyboy.stop(save=False)
    return rom, state
