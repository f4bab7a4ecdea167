#!/usr/bin/env python3
"""Seeds for the flight-recorder fuzz targets (see docs/fuzzing.md).

    python3 seeds.py                 # corpus/flight_dump: two small dumps
    python3 seeds.py DUMP.ndaprec    # also corpus/checkpoint_restore: its checkpoints

The dumps are written from docs/flight-recorder.md's tables alone, so
`parse_dump` accepting them is also a check of that document.
"""
import pathlib
import random
import struct
import sys

HERE = pathlib.Path(__file__).resolve().parent
RECORD, SLOT, PAYLOAD = 880, 4120, 4096


def fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def dump(version: int, checkpoints: int, records: int = 3, first: int = 100) -> bytes:
    config = b"[loop]\nrate_hz = 1000\n"
    head = b"NDAPFREC" + struct.pack("<IIII", version, 104 + len(config), RECORD, 1)
    head += struct.pack("<QQQQQ", records, first, 1000, 0, 123)
    head += b"panda7".ljust(16, b"\0") + struct.pack("<II", 7, 1000)
    head += struct.pack("<QII", fnv1a64(config), len(config), checkpoints)
    assert len(head) == 104
    out = head + config
    for k in range(records):
        r = bytearray(RECORD)
        struct.pack_into("<Q", r, 0, first + k)  # cycle
        struct.pack_into("<I", r, 32, 17)  # flags: state received, command
        struct.pack_into("<d", r, 744, 0.1 * k)  # command.q[0]
        out += bytes(r)
    for j in range(checkpoints):
        payload = bytes(random.Random(j).randrange(256) for _ in range(200))
        out += struct.pack("<QIIQ", first + 1 + j, len(payload), 0, fnv1a64(payload))
        out += payload.ljust(PAYLOAD, b"\0")
    return out


def checkpoints_of(path: pathlib.Path):
    f = path.read_bytes()
    header_len = struct.unpack_from("<I", f, 12)[0]
    count = struct.unpack_from("<Q", f, 24)[0]
    n = struct.unpack_from("<I", f, 100)[0]
    at = header_len + count * RECORD
    for _ in range(n):
        cycle, length, _, h = struct.unpack_from("<QIIQ", f, at)
        payload = f[at + 24 : at + 24 + length]
        assert fnv1a64(payload) == h, f"{path}: checkpoint of cycle {cycle} is corrupt"
        yield cycle, payload
        at += SLOT


def main() -> None:
    corpus = HERE / "corpus" / "flight_dump"
    corpus.mkdir(parents=True, exist_ok=True)
    (corpus / "v2_two_checkpoints").write_bytes(dump(2, 2))
    (corpus / "v1_no_checkpoints").write_bytes(dump(1, 0))
    for arg in sys.argv[1:]:
        out = HERE / "corpus" / "checkpoint_restore"
        out.mkdir(parents=True, exist_ok=True)
        for cycle, payload in checkpoints_of(pathlib.Path(arg)):
            # The target's input: cycle (u32), profile byte (0 = panda7), payload.
            (out / f"cycle_{cycle}").write_bytes(struct.pack("<I", cycle & 0xFFFFF) + b"\0" + payload)


if __name__ == "__main__":
    main()
