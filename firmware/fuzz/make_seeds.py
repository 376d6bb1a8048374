"""Write the fuzz target's seed corpus: valid conversations with a module, in its record format."""

from __future__ import annotations

import sys
from pathlib import Path

import hmodquad.protocol as P
from hmodquad.presets import preset_structure
from hmodquad.trajectory import Trajectory


def record(packet: bytes, steps: int = 1) -> bytes:
    return bytes([len(packet)]) + packet + bytes([steps])


def upload(kind: int, data: bytes) -> bytes:
    out = record(P.UploadBegin(kind, len(data), P.crc32(data)).encode())
    out += b"".join(record(c.encode()) for c in P.chunks(kind, data))
    return out + record(P.UploadCommit(kind).encode())


def conversation(preset: str, index: int) -> bytes:
    spec = preset_structure(preset)
    out = upload(P.UPLOAD_CONFIG, P.encode_config(spec, index))
    out += upload(P.UPLOAD_PROGRAM, P.encode_program([(2.0, Trajectory(kind="hover", z=1.0)), (0.0, Trajectory(kind="circle", z=1.0, x=-0.5))]))
    host = 0
    for k in range(60):  # 60 beacons, 10.5 ms apart: the target advances 2 ms a step and 0.5 ms a record
        host += 10500
        out += record(P.SyncBeacon(k, host, P.BEACON_BROADCAST).encode(), steps=5)
        if k % 10 == 0:
            out += record(P.SyncRequest(k, host).encode(), steps=0) + record(P.SyncRtt(k, 2000).encode(), steps=0)
    out += record(P.Mocap.from_pose(host, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)).encode())
    out += record(P.Arm().encode()) + record(P.Start(host + 5000).encode(), 10)
    out += record(P.Mocap.from_pose(host + 30000, (0.0, 0.01, 1.0), (1.0, 0.0, 0.0, 0.0)).encode(), 20)
    out += record(P.Land().encode(), 50) + record(P.Emergency().encode()) + record(P.Disarm().encode())
    return out


def main(folder: str) -> None:
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    for preset, n in (("helix4", 1), ("rect5", 2), ("rect6", 4)):
        for i in range(n):
            (d / f"{preset}-{i}").write_bytes(conversation(preset, i))
    (d / "status").write_bytes(record(P.StatusRequest().encode()))


if __name__ == "__main__":
    main(sys.argv[1])
