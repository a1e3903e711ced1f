"""A run's checkpoint (``checkpoint.safetensors``, written by the Rust trainer) opens from Python
with ``safetensors.numpy``: the networks, optimiser moments and replay buffer as named arrays,
the run's state as JSON in the header, and the checksum reproducible from its documented
definition (amcbf-ddpg's ``state`` module). The file is the fuzzing seed of a small real run."""

import json
import pathlib

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

ROOT = pathlib.Path(__file__).resolve().parents[3]
CHECKPOINT = ROOT / "fuzz" / "corpus" / "checkpoint" / "run.safetensors"


def fnv1a(h, data):
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def test_a_checkpoint_opens_with_safetensors_numpy_and_its_checksum_checks_out():
    tensors = load_file(str(CHECKPOINT))
    with safe_open(str(CHECKPOINT), "np") as f:
        header = json.loads(f.metadata()["amcbf"])
    assert header["format"] == "amcbf-run-state" and header["episode"] == 2
    n = tensors["replay.r"].shape[0]
    state, task, action = header["replay_widths"]
    assert tensors["replay.x"].shape == (n, state) and tensors["replay.task"].shape == (n, task)
    assert tensors["replay.u_r"].shape == (n, action) and tensors["replay.done"].dtype == np.uint8
    assert tensors["actor.0"].ndim == 2 and "adam.actor.m.0" in tensors and "critic1.0" in tensors
    # The checksum: FNV-1a over the header without its checksum, then each tensor's name, a zero
    # byte, its type, its shape (u64 little-endian) and its bytes, in name order.
    recorded = header["checksum"]
    header["checksum"] = ""
    h = fnv1a(0xCBF29CE484222325, json.dumps(header, separators=(",", ":")).encode())
    dtype = {np.dtype("float64"): "F64", np.dtype("uint8"): "U8"}
    for name in sorted(tensors):
        a = tensors[name]
        h = fnv1a(h, name.encode() + b"\0" + dtype[a.dtype].encode())
        h = fnv1a(h, b"".join(int(d).to_bytes(8, "little") for d in a.shape))
        h = fnv1a(h, a.astype(a.dtype.newbyteorder("<")).tobytes())
    assert f"{h:016x}" == recorded
