"""Checkpoints as data, not pickles.

``dumps(obj) -> bytes`` / ``loads(bytes) -> obj`` for nested dict / list / tuple of numpy arrays,
numpy scalars and Python int (any size: RNG states) / float / bool / str / None. The bytes are one
``.npz`` file (a zip of ``.npy`` members, read back with ``allow_pickle=False``): the arrays as
members ``a0``, ``a1``, ... and the structure with every scalar as one JSON member
``__gpsexp__``. Floats are stored as their IEEE-754 bits, so the round trip is bit-exact (-0.0,
nan payloads, inf), and so are dtypes, shapes, 0-d and empty arrays, tuples vs lists and dict key
types and order. The zip's CRC-32 per member catches corrupted bytes; anything that is not a
well-formed checkpoint (tampered, truncated, foreign) raises ``CheckpointError`` with one line.

Smaller, still bit-exact (version 2): the members are deflated (``dumps(deflate=False)``: stored,
for the resume state rewritten every iteration), and a stack of square matrices
(..., n, n) that is symmetric bit for bit (covariances, cost Hessians) keeps its upper triangle
only, one that is lower triangular (Cholesky factors, +0.0 above the diagonal) its lower
triangle; both are rebuilt exactly. Version 1 files (uncompressed, whole matrices) still load.
"""
from __future__ import annotations

from gpsexp.checks import one_line

import io
import json
import struct
import zipfile

import numpy as np

__all__ = ["dumps", "loads", "CheckpointError"]

_TREE = "__gpsexp__"
_FORMAT = "gpsexp-checkpoint"
_VERSION = 2
_READS = (1, 2)


class CheckpointError(ValueError):
    """Bytes that are not a readable gpsexp checkpoint (one-line message)."""


def _float_bits(x: float) -> str:
    return struct.pack("<d", x).hex()


def _bits_float(s: str) -> float:
    b = bytes.fromhex(s)
    if len(b) != 8:
        raise ValueError("bad float")
    return struct.unpack("<d", b)[0]


def _triangle(arr: np.ndarray) -> str | None:
    """"u" for a stack of bitwise-symmetric square float matrices, "l" for bitwise lower-triangular
    ones (+0.0 above the diagonal), else None."""
    if arr.ndim < 2 or arr.shape[-1] != arr.shape[-2] or arr.shape[-1] < 2 or arr.dtype.kind != "f" \
            or arr.size == 0:
        return None
    bits = arr.view(np.dtype(f"u{arr.dtype.itemsize}"))
    if np.array_equal(bits, np.swapaxes(bits, -1, -2)):
        return "u"
    if not np.triu(bits, 1).any():
        return "l"
    return None


def _packed(arr: np.ndarray, tri: str) -> np.ndarray:
    n = arr.shape[-1]
    i, j = np.triu_indices(n) if tri == "u" else np.tril_indices(n)
    return np.ascontiguousarray(arr[..., i, j])


def _unpacked(packed: np.ndarray, tri: str, n: int) -> np.ndarray:
    out = np.zeros(packed.shape[:-1] + (n, n), dtype=packed.dtype)
    i, j = np.triu_indices(n) if tri == "u" else np.tril_indices(n)
    if packed.shape[-1] != len(i):
        raise ValueError("bad triangle")
    out[..., i, j] = packed
    if tri == "u":
        out[..., j, i] = packed
    return out


def _encode(obj, arrays: dict):
    """obj -> JSON node; arrays collected into ``arrays`` (name -> ndarray)."""
    if isinstance(obj, (np.ndarray, np.generic)):  # first: np.float64 is also a Python float
        arr = np.asarray(obj)
        if arr.dtype.hasobject or arr.dtype.fields is not None or arr.dtype.kind == "V":
            raise TypeError(f"checkpoint: cannot store an array of dtype {arr.dtype} without pickle")
        name = f"a{len(arrays)}"
        tri = None if isinstance(obj, np.generic) else _triangle(arr)
        if tri is not None:
            arrays[name] = _packed(arr, tri)
            return {"a": name, tri: arr.shape[-1]}
        arrays[name] = arr
        return {"s" if isinstance(obj, np.generic) else "a": name}
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return {"i": str(int(obj))}  # decimal string: any size, never confused with a float
    if isinstance(obj, float):
        return {"f": _float_bits(obj)}
    if isinstance(obj, dict):
        return {"d": [[_encode(k, arrays), _encode(v, arrays)] for k, v in obj.items()]}
    if isinstance(obj, list):
        return {"l": [_encode(v, arrays) for v in obj]}
    if isinstance(obj, tuple):
        return {"t": [_encode(v, arrays) for v in obj]}
    raise TypeError(f"checkpoint: cannot store a {type(obj).__name__} (allowed: dict, list, tuple, "
                    f"numpy array or scalar, int, float, bool, str, None)")


def dumps(obj, deflate: bool = True) -> bytes:
    """The checkpoint bytes of ``obj`` (TypeError for anything but the allowed plain data).
    ``deflate=False`` stores the members uncompressed (the per-iteration resume state: written every
    iteration, removed at the end, where deflating 8 MB would cost about 0.3 s per iteration)."""
    arrays: dict = {}
    tree = {"format": _FORMAT, "version": _VERSION, "root": _encode(obj, arrays)}
    text = json.dumps(tree, separators=(",", ":"), allow_nan=False).encode()
    buf = io.BytesIO()
    # deflate at level 1: most of level 6's gain on float data, at two thirds of its time
    mode = zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=mode, compresslevel=1 if deflate else None) as z:
        for name, arr in {_TREE: np.frombuffer(text, dtype=np.uint8), **arrays}.items():
            with z.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)
    return buf.getvalue()


def _decode(node, arrays):
    if node is None or isinstance(node, (bool, str)):
        return node
    if isinstance(node, dict) and len(node) == 2 and "a" in node:  # a packed triangle
        (tri, n), = [(k, v) for k, v in node.items() if k != "a"]
        if tri not in ("u", "l") or not isinstance(n, int):
            raise ValueError(f"bad node {str(node)[:40]!r}")
        return _unpacked(arrays[node["a"]], tri, n)
    if not isinstance(node, dict) or len(node) != 1:
        raise ValueError(f"bad node {str(node)[:40]!r}")
    (tag, val), = node.items()
    if tag == "i":
        if not isinstance(val, str):
            raise ValueError("bad int")
        return int(val)
    if tag == "f":
        return _bits_float(val)
    if tag in ("a", "s"):
        arr = arrays[val]
        return arr[()] if tag == "s" else arr
    if tag == "d":
        out = {}
        for kv in val:
            k, v = kv  # exactly two
            out[_decode(k, arrays)] = _decode(v, arrays)
        return out
    if tag in ("l", "t"):
        items = [_decode(v, arrays) for v in val]
        return items if tag == "l" else tuple(items)
    raise ValueError(f"unknown tag {tag!r}")


def loads(data: bytes):
    """The object ``dumps`` stored; CheckpointError (one line) for anything else."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise CheckpointError(f"not a gpsexp checkpoint: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if not data.startswith(b"PK\x03\x04"):
        raise CheckpointError(f"not a gpsexp checkpoint ({len(data)} bytes, not an npz/zip file)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            names = set(z.files)
            if _TREE not in names:
                raise CheckpointError("not a gpsexp checkpoint (an npz file without its structure entry)")
            tree = json.loads(z[_TREE].tobytes().decode())
            if not isinstance(tree, dict) or tree.get("format") != _FORMAT:
                raise CheckpointError("not a gpsexp checkpoint (unknown format marker)")
            if tree.get("version") not in _READS:
                raise CheckpointError(f"gpsexp checkpoint version {tree.get('version')!r} is not "
                                      f"supported (this gpsexp reads version {_VERSION})")
            arrays = {n: z[n] for n in names if n != _TREE}
        return _decode(tree["root"], arrays)
    except CheckpointError:
        raise
    except Exception as exc:  # zipfile, numpy header, JSON, structure: all mean "unreadable"
        raise CheckpointError(f"corrupt or truncated gpsexp checkpoint ({one_line(exc, 200)})") from None
