"""Helpers shared by the Python tests (on the path when unittest discovers tests/python)."""

import json
import struct


def tensors(path):
    """A safetensors file's tensor entries and data, without its metadata (which holds
    wall-clock times): what two runs that should agree are compared by."""
    with open(path, "rb") as f:
        data = f.read()
    n = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8:8 + n])
    header.pop("__metadata__", None)
    return header, data[8 + n:]
