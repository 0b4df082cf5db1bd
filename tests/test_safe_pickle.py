"""The allow-list unpickler: hostile pickles are refused without running anything; numpy pickles of numpy 1.x and
2 in protocols 2 to 5 load; the allow-list is the caller's."""

import collections
import io
import os
import pickle
import pickletools
import shlex

import numpy as np
import pytest

from dcling_jax.safe_pickle import DATASET_GLOBALS, RefusedGlobal, unpickle


class Payload:
    """Pickles as a call that creates `marker` when unpickled by the standard unpickler."""

    def __init__(self, kind: str, marker):
        self.kind, self.marker = kind, str(marker)

    def __reduce__(self):
        if self.kind == "os.system":
            return os.system, (f"touch {shlex.quote(self.marker)}",)
        if self.kind == "exec":
            return exec, (f"open({self.marker!r}, 'w').close()",)
        return open, (self.marker, "w")


KINDS = ("os.system", "exec", "open")


def global_name(kind: str) -> str:
    """The `module.name` the pickle of a Payload of `kind` refers to (os.system is posix.system on Linux)."""
    return {"os.system": f"{os.system.__module__}.system", "exec": "builtins.exec", "open": f"{open.__module__}.open"}[kind]


def as_numpy1(data: bytes) -> bytes:
    """`data` as numpy 1.x pickles it: `numpy.core.` where numpy 2 writes `numpy._core.` (frames are dropped, as
    they hold byte counts; they are optional)."""
    ops = list(pickletools.genops(data))
    ends = [pos for _, _, pos in ops[1:]] + [len(data)]
    out = bytearray()
    for (op, arg, pos), end in zip(ops, ends):
        chunk = data[pos:end]
        if op.name == "FRAME":
            continue
        if op.name == "GLOBAL":
            chunk = chunk.replace(b"numpy._core.", b"numpy.core.")
        elif op.name == "SHORT_BINUNICODE" and arg.startswith("numpy._core."):
            text = arg.replace("numpy._core.", "numpy.core.").encode()
            chunk = b"\x8c" + bytes([len(text)]) + text
        out += chunk
    return bytes(out)


@pytest.mark.parametrize("kind", KINDS)
def test_the_payloads_do_run_code_under_the_standard_unpickler(kind, tmp_path):
    pickle.loads(pickle.dumps(Payload(kind, tmp_path / "ran")))
    assert (tmp_path / "ran").exists()


@pytest.mark.parametrize("kind", KINDS)
def test_a_payload_is_refused_by_name_and_never_runs(kind, tmp_path):
    data = pickle.dumps({"position": [[0.0, 0.0]], "yaw": [Payload(kind, tmp_path / "ran")]})
    with pytest.raises(RefusedGlobal) as err:
        unpickle(io.BytesIO(data))
    assert err.value.name == global_name(kind)
    assert global_name(kind) in str(err.value)
    assert not (tmp_path / "ran").exists()


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
@pytest.mark.parametrize("numpy_major", [1, 2])
def test_numpy_arrays_dtypes_and_scalars_load_in_every_protocol(protocol, numpy_major):
    value = {"position": np.arange(6.0).reshape(3, 2), "yaw": np.arange(3, dtype=np.float32), "scalar": np.float64(2.5),
             "list": [[0.5, 1.0], (2, "text", None, True)]}
    data = pickle.dumps(value, protocol=protocol)
    if numpy_major == 1:
        data = as_numpy1(data)
        assert b"numpy.core." in data and b"numpy._core." not in data
    got = unpickle(io.BytesIO(data))
    np.testing.assert_array_equal(got["position"], value["position"])
    assert got["yaw"].dtype == np.float32 and got["scalar"] == 2.5 and got["list"] == value["list"]


def test_the_allow_list_is_the_callers():
    data = pickle.dumps(collections.OrderedDict(a=1))
    with pytest.raises(RefusedGlobal, match="collections.OrderedDict"):
        unpickle(io.BytesIO(data))
    assert unpickle(io.BytesIO(data), DATASET_GLOBALS | {"collections.OrderedDict"}) == {"a": 1}
    with pytest.raises(RefusedGlobal, match="numpy.ndarray"):
        unpickle(io.BytesIO(pickle.dumps(np.zeros(2), protocol=3)), {"numpy._core.multiarray._reconstruct"})
