"""gpsexp.checkpoint: bit-exact round trip of plain data; anything else is one CheckpointError."""
from __future__ import annotations

import io
import json
import pickle
import zipfile

import numpy as np
import pytest

from gpsexp import checkpoint
from gpsexp.checkpoint import CheckpointError, dumps, loads


def _same(a, b) -> bool:
    """Bit-exact structural equality: types, dtypes, shapes, bytes, key order."""
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, np.generic):
        return a.dtype == b.dtype and a.tobytes() == b.tobytes()
    if isinstance(a, float):
        return np.float64(a).tobytes() == np.float64(b).tobytes()
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(k1, k2) and _same(a[k1], b[k2]) for k1, k2 in zip(a, b))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def _sample_tree():
    rng = np.random.default_rng(7)
    nan_payload = np.frombuffer(np.uint64(0x7FF8DEADBEEF0001).tobytes(), dtype=np.float64)[0]
    return {
        "rng": np.random.default_rng(123).bit_generator.state,  # PCG64: 128-bit ints
        "big": -(2 ** 200) + 17, "zero": 0, "t": True, "f": False, "none": None, "s": "ünï\u2603",
        "floats": [0.0, -0.0, float("nan"), float("inf"), float("-inf"), 5e-324, 1.7976931348623157e308,
                   float(nan_payload)],
        "tuple": (1, 2.5, ("x", None)),
        3: "int key", (1, 2): "tuple key", None: "none key",
        "arrays": [
            rng.standard_normal((3, 4)), np.array(-0.0), np.array([np.nan, -np.inf, np.inf, -0.0]),
            np.zeros((0, 5)), np.zeros((2, 0, 3), dtype=np.int8), np.arange(6, dtype=np.uint16).reshape(2, 3),
            np.asfortranarray(rng.standard_normal((3, 2))), rng.standard_normal((4, 4))[::2, 1:],
            (rng.standard_normal(3) + 1j * rng.standard_normal(3)).astype(np.complex64),
            np.array([True, False]), np.array(["ab", "c"]), rng.standard_normal(5).astype(np.float32),
            np.array([nan_payload]), np.array(2 ** 63 - 1, dtype=np.int64),
        ],
        "scalars": [np.float64(-0.0), np.int64(-3), np.float32(np.nan), np.bool_(True), np.uint8(255)],
        "empty": {"l": [], "d": {}, "t": ()},
    }


def test_round_trip_is_bit_exact():
    tree = _sample_tree()
    back = loads(dumps(tree))
    assert _same(tree, back)
    assert _same(back, loads(dumps(back)))
    # the checker itself distinguishes what the round trip must keep
    assert not _same(0.0, -0.0) and not _same([1], (1,)) and not _same(np.zeros(2), np.zeros(2, np.float32))
    assert not _same(np.zeros((2, 1)), np.zeros((1, 2))) and not _same(1, True)


def test_rng_state_restores_the_stream():
    g = np.random.default_rng(5)
    g.standard_normal(11)
    h = np.random.default_rng(0)
    h.bit_generator.state = loads(dumps(g.bit_generator.state))
    assert np.array_equal(g.standard_normal(100), h.standard_normal(100))


def test_file_is_a_plain_npz_without_pickles():
    data = dumps({"a": np.ones(3), "b": [1, 2.0]})
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        assert sorted(z.files) == ["__gpsexp__", "a0"]
        tree = json.loads(z["__gpsexp__"].tobytes())
        assert tree["format"] == "gpsexp-checkpoint" and tree["version"] == 2


@pytest.mark.parametrize("bad", [object(), {1, 2}, np.array([object()], dtype=object), b"bytes",
                                 np.zeros(2, dtype=[("a", "f8")]), lambda: 0])
def test_dumps_refuses_what_needs_pickle(bad):
    with pytest.raises(TypeError, match="checkpoint: cannot store"):
        dumps({"x": [bad]})


def test_truncated_at_every_length_is_one_error():
    data = dumps({"K": np.arange(12.0).reshape(3, 4), "n": 3, "x": 0.5})
    for n in range(len(data)):
        with pytest.raises(CheckpointError) as e:
            loads(data[:n])
        assert "\n" not in str(e.value)


def test_every_flipped_byte_is_detected_or_harmless():
    """Flip each byte: either one CheckpointError, or (zip timestamps, unused header fields) the
    very same content; never a silently different checkpoint."""
    tree = {"K": np.arange(6.0).reshape(2, 3), "n": 2 ** 70, "x": -0.0, "s": "abc", "l": [None, True]}
    data = dumps(tree)
    errors = harmless = 0
    for i in range(len(data)):
        bad = bytearray(data)
        bad[i] ^= 0x5A
        try:
            back = loads(bytes(bad))
        except CheckpointError as exc:
            assert "\n" not in str(exc)
            errors += 1
            continue
        assert _same(tree, back), f"byte {i}: silently changed content"
        harmless += 1
    assert errors > len(data) // 2  # the data members are all covered


@pytest.mark.parametrize("make", [
    lambda: b"",
    lambda: b"hello world",
    lambda: pickle.dumps({"algo": {}, "rows": []}),
    lambda: np.random.default_rng(0).bytes(4096),
    lambda: b"PK\x03\x04" + b"\x00" * 100,
])
def test_foreign_bytes(make):
    with pytest.raises(CheckpointError, match="not a gpsexp checkpoint|corrupt or truncated"):
        loads(make())


def _zip(members: dict) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for k, v in members.items():
            z.writestr(k, v)
    return buf.getvalue()


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _tree_entry(obj) -> np.ndarray:
    return np.frombuffer(json.dumps(obj).encode(), dtype=np.uint8)


@pytest.mark.parametrize("data, match", [
    (lambda: _zip({"readme.txt": "hi"}), "without its structure|corrupt"),
    (lambda: _npz(x=np.ones(2)), "without its structure"),
    (lambda: _npz(__gpsexp__=np.frombuffer(b"{not json", np.uint8)), "corrupt"),
    (lambda: _npz(__gpsexp__=_tree_entry({"format": "other", "version": 1, "root": None})), "format marker"),
    (lambda: _npz(__gpsexp__=_tree_entry({"format": "gpsexp-checkpoint", "version": 99, "root": None})),
     "version 99"),
    (lambda: _npz(__gpsexp__=_tree_entry({"format": "gpsexp-checkpoint", "version": 1, "root": {"a": "a7"}})),
     "corrupt"),
    (lambda: _npz(__gpsexp__=_tree_entry({"format": "gpsexp-checkpoint", "version": 1, "root": {"q": 1}})),
     "unknown tag"),
    (lambda: _npz(__gpsexp__=_tree_entry({"format": "gpsexp-checkpoint", "version": 1, "root": [1]})),
     "bad node"),
    (lambda: _npz(__gpsexp__=_tree_entry({"format": "gpsexp-checkpoint", "version": 1}),
                  a0=np.array([object()], dtype=object)), "corrupt"),
])
def test_well_formed_zip_but_not_a_checkpoint(data, match):
    with pytest.raises(CheckpointError, match=match) as e:
        loads(data())
    assert "\n" not in str(e.value)


def test_lqr_state_round_trip_continues_identically():
    """The algorithm's full state (controllers, GMM prior, RNG) survives the round trip: the
    algorithm rebuilt from the bytes iterates exactly like the original."""
    from gpsexp.algos.lqr import LQR
    from gpsexp.config import compose
    from gpsexp.tasks import make_task

    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(compose(["task=reach2d", "samples=3"]), resolve=True)
    task = make_task(cfg["task"])

    def build():
        return LQR(task, dict(cfg["algo"]), dict(cfg["prior"]), 3, np.random.default_rng(1))

    a = build()
    a.iterate()
    a.iterate()
    state = a.state_dict()
    data = dumps(state)
    assert _same(state, loads(data))
    b = build()
    b.load_state_dict(loads(data))
    la, lb = a.iterate(), b.iterate()
    for k, v in la.metrics.items():
        if not k.startswith("time"):
            assert np.float64(v).tobytes() == np.float64(lb.metrics[k]).tobytes(), k
    assert _same(loads(dumps(a.state_dict())), loads(dumps(b.state_dict())))
    assert checkpoint.loads(checkpoint.dumps(a.state_dict())) is not None


def test_symmetric_and_triangular_stacks_keep_a_triangle_and_come_back_bit_for_bit():
    """Covariances (bitwise symmetric, with -0.0, nan and inf entries mirrored) keep their upper
    triangle, Cholesky factors (+0.0 above the diagonal) their lower one; a matrix that is almost
    symmetric (one bit off) or has -0.0 above the diagonal is stored whole; all round-trip exactly."""
    rng = np.random.default_rng(0)
    A = rng.standard_normal((7, 5, 5))
    S = A @ np.swapaxes(A, -1, -2)
    S[0, 1, 2] = S[0, 2, 1] = -0.0
    S[1, 0, 4] = S[1, 4, 0] = np.nan
    S[2, 3, 1] = S[2, 1, 3] = np.inf
    L = np.linalg.cholesky(A @ np.swapaxes(A, -1, -2) + 5 * np.eye(5))
    near = S.copy()
    near[3, 0, 1] = np.nextafter(near[3, 0, 1], np.inf)
    negzero = L.copy()
    negzero[0, 0, 3] = -0.0
    tree = {"S": S, "L": L, "near": near, "negzero": negzero, "rect": rng.standard_normal((3, 4, 5)),
            "one": np.ones((4, 1, 1)), "f32": S.astype(np.float32)}
    data = dumps(tree)
    back = loads(data)
    for k, v in tree.items():
        assert back[k].dtype == v.dtype and back[k].shape == v.shape and back[k].tobytes() == v.tobytes(), k
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        nodes = json.loads(z["__gpsexp__"].tobytes())["root"]["d"]
        kinds = {k: set(node) - {"a"} for k, node in nodes}
        sizes = {k: z[node["a"]].shape for k, node in nodes}
    assert kinds["S"] == {"u"} and sizes["S"] == (7, 15) and kinds["f32"] == {"u"}
    assert kinds["L"] == {"l"} and sizes["L"] == (7, 15)
    assert kinds["near"] == kinds["negzero"] == kinds["rect"] == kinds["one"] == set()


def test_a_version_1_file_still_loads():
    """The first format: whole matrices in an uncompressed npz."""
    S = np.eye(3) * 2.0
    v1 = _npz(__gpsexp__=_tree_entry({"format": "gpsexp-checkpoint", "version": 1,
                                      "root": {"d": [["cov", {"a": "a0"}], ["n", {"i": "3"}]]}}), a0=S)
    back = loads(v1)
    assert back["n"] == 3 and back["cov"].tobytes() == S.tobytes()


def test_checkpoints_are_compressed():
    """A controller-like tree of smooth data takes well under its raw size."""
    t = np.linspace(0, 1, 100)
    K = np.repeat(np.outer(t, np.ones(30))[:, None, :], 7, axis=1)
    cov = np.repeat(np.eye(7)[None], 100, axis=0) * 0.5
    data = dumps({"K": K, "cov": cov})
    assert len(data) < 0.5 * (K.nbytes + cov.nbytes)


def test_an_undeflated_checkpoint_is_stored_and_reads_back_the_same():
    """``deflate=False`` (the per-iteration resume state): zip members stored, contents identical."""
    import zipfile

    tree = {"S": np.eye(4)[None].repeat(3, 0), "n": 7, "K": np.arange(24.0).reshape(2, 3, 4)}
    data = dumps(tree, deflate=False)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_STORED}
    back = loads(data)
    assert back["n"] == 7 and all(back[k].tobytes() == tree[k].tobytes() for k in ("S", "K"))
    assert len(dumps(tree)) < len(data)
