"""Reading a `torch.save` file that pickles whole objects (the public ViNT and GNM checkpoints) without running
code, without torch and without the public code installed.

The public training loop saves `{"epoch", "model": <the model object>, "optimizer", "avg_total_test_loss",
"scheduler"}`; `torch.load(weights_only=True)` refuses it (it names the model's class) and `weights_only=False`
would import and run whatever the file names. Here `data.pkl` is read by an allow-list unpickler
(`dcling_jax.safe_pickle`) in which
- the model's, the optimiser's and the scheduler's classes (`STAND_IN_PREFIXES`: the public packages, torch.nn,
  torch.optim, torchvision, efficientnet_pytorch, warmup_scheduler) become inert stand-ins that only record the
  state the file gives them; nothing of theirs is imported or called;
- tensors are rebuilt by this module from the archive's storages into numpy arrays (`torch._utils._rebuild_tensor_v2`,
  `_rebuild_parameter`, the typed storage classes of `STORAGE_DTYPES`);
- builtin containers, OrderedDict / defaultdict, numpy scalars and dtypes, and `_codecs.encode` are the real ones;
- any other global is refused with one line naming it, before it is imported.

`read_model_state_dict(path)` then walks the stand-in of `checkpoint["model"]` (through a DataParallel wrapper's
`module`) as `nn.Module.state_dict()` does: each module's parameters, then its persistent buffers, then its
children, keys joined with '.'. It returns the model's class name beside the state dict.
"""

from __future__ import annotations

import collections
import io
import pickle
import pickletools
import zipfile
from pathlib import Path

import ml_dtypes
import numpy as np

from dcling_jax.errors import UserError
from dcling_jax.safe_pickle import DATASET_GLOBALS, AllowListUnpickler, RefusedGlobal

STAND_IN_PREFIXES = ("vint_train.", "torch.nn.", "torch.optim.", "torchvision.", "efficientnet_pytorch.",
                     "warmup_scheduler.", "torch._C._nn.")
STORAGE_DTYPES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "BFloat16Storage": ml_dtypes.bfloat16, "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16,
    "CharStorage": np.int8, "ByteStorage": np.uint8, "BoolStorage": np.bool_,
}
REAL_GLOBALS = DATASET_GLOBALS | {"builtins.dict", "builtins.set", "builtins.list", "builtins.tuple",
                                  "collections.OrderedDict", "collections.defaultdict"}
DATA_PARALLEL = "torch.nn.parallel.data_parallel.DataParallel"


class CheckpointReadError(UserError, ValueError):
    """A checkpoint file this reader cannot or will not read; the message names the file."""


class StandIn:
    """An inert object in place of a class the file names: it keeps the arguments and the state it is given."""

    torch_class = "?"

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs, self.state = args, kwargs, None

    def __setstate__(self, state):
        self.state = state

    def __repr__(self) -> str:
        return f"<stand-in for {self.torch_class}>"


class _Storage:
    """A typed storage class named by the file: `dtype` is what its bytes hold."""

    def __init__(self, dtype):
        self.dtype = np.dtype(dtype)


class Tensor(np.ndarray):
    """A rebuilt tensor: a numpy array hashed by identity, as torch tensors are (the optimiser's state is a dict
    keyed by parameters). `np.asarray` gives the plain array."""

    __hash__ = object.__hash__


def _rebuild_tensor(storage: np.ndarray, offset: int, size, stride, *_rest) -> Tensor:
    if not size:
        return np.array(storage[offset]).view(Tensor)
    if 0 in size:
        return np.zeros(tuple(size), storage.dtype).view(Tensor)
    strides = tuple(s * storage.itemsize for s in stride)
    needed = offset + 1 + sum((n - 1) * s for n, s in zip(size, stride))
    if needed > storage.size:
        raise pickle.UnpicklingError(f"a tensor of shape {tuple(size)} reaches past its storage of {storage.size}")
    return np.lib.stride_tricks.as_strided(storage[offset:], tuple(size), strides).copy().view(Tensor)


def _rebuild_parameter(data: Tensor, *_rest) -> Tensor:
    return data


class _CheckpointUnpickler(AllowListUnpickler):
    """The project's allow-list unpickler (REAL_GLOBALS) with the tensor rebuilders, the storage classes and
    stand-ins resolved before it."""

    def __init__(self, file, archive: zipfile.ZipFile, root: str):
        super().__init__(file, REAL_GLOBALS)
        self.archive, self.root = archive, root
        self.stand_ins: dict[str, type] = {}

    def find_class(self, module: str, name: str):
        module = "builtins" if module == "__builtin__" else module
        full = f"{module}.{name}"
        if full == "torch._utils._rebuild_tensor_v2":
            return _rebuild_tensor
        if full == "torch._utils._rebuild_parameter":
            return _rebuild_parameter
        if module == "torch" and name in STORAGE_DTYPES:
            return _Storage(STORAGE_DTYPES[name])
        if full.startswith(STAND_IN_PREFIXES):
            if full not in self.stand_ins:
                self.stand_ins[full] = type(name, (StandIn,), {"torch_class": full})
            return self.stand_ins[full]
        return super().find_class(module, name)  # REAL_GLOBALS, or RefusedGlobal

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage" and isinstance(pid[1], _Storage)):
            raise pickle.UnpicklingError(f"an unknown persistent id {pid!r:.80}")
        _, storage, key, _location, numel = pid
        try:
            data = self.archive.read(f"{self.root}/data/{key}")
        except KeyError:
            raise pickle.UnpicklingError(f"storage {key!r} is missing from the archive") from None
        array = np.frombuffer(data, storage.dtype)  # little-endian, as checked
        if array.size < numel:
            raise pickle.UnpicklingError(f"storage {key} holds {array.size} numbers, the file says {numel}")
        return array


def _data_pkl(names: list[str]) -> str | None:
    """The archive member that holds the pickle (`<root>/data.pkl`), or None."""
    pkl = [n for n in names if n.endswith("/data.pkl") and n.count("/") == 1]
    return pkl[0] if len(pkl) == 1 else None


def pickle_globals(path: str | Path) -> tuple[set[str], set[str]]:
    """Classes referenced and strings used by the pickle inside a torch zip file, read from its opcodes without
    unpickling. Raises zipfile.BadZipFile, ValueError or EOFError for what is not a readable torch zip."""
    globals_, strings = set(), set()
    with zipfile.ZipFile(path) as archive:
        name = _data_pkl(archive.namelist())
        if name is None:
            raise ValueError(f"{path}: not a torch.save archive (no data.pkl)")
        data = archive.read(name)
    last_strings: list[str] = []
    for op, arg, _ in pickletools.genops(data):
        if op.name == "GLOBAL":
            globals_.add(str(arg).replace(" ", "."))
        elif isinstance(arg, str):
            strings.add(arg)
            last_strings = (last_strings + [arg])[-2:]
        elif op.name == "STACK_GLOBAL" and len(last_strings) == 2:
            globals_.add(".".join(last_strings))
    return globals_, strings


def read_checkpoint_object(path: str | Path):
    """The object a torch.save zip archive pickles, with stand-ins for model classes and numpy arrays for tensors."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            pkl = _data_pkl(names)
            if pkl is None:
                raise CheckpointReadError(f"{path}: not a torch.save archive (no data.pkl)")
            root = pkl.split("/")[0]
            byteorder = archive.read(f"{root}/byteorder").decode().strip() if f"{root}/byteorder" in names else "little"
            if byteorder != "little":
                raise CheckpointReadError(f"{path}: a big-endian archive, which this reader does not support")
            return _CheckpointUnpickler(io.BytesIO(archive.read(pkl)), archive, root).load()
    except RefusedGlobal as err:
        raise CheckpointReadError(f"{path}: {err}; refused, nothing was run") from None
    except (zipfile.BadZipFile, OSError) as err:
        raise CheckpointReadError(f"{path}: cannot read the archive ({err})") from None
    except (pickle.UnpicklingError, EOFError, TypeError, ValueError, AttributeError, KeyError, IndexError) as err:
        raise CheckpointReadError(f"{path}: not a checkpoint this reader understands ({type(err).__name__}: {err})") from None


def module_state_dict(module: StandIn, prefix: str = "") -> dict[str, np.ndarray]:
    """What `nn.Module.state_dict()` gives for the stand-in of a module: parameters, persistent buffers, then
    each child's, in registration order."""
    state = module.state if isinstance(module, StandIn) else None
    if not isinstance(state, dict) or "_modules" not in state:
        raise ValueError(f"{prefix or 'the model'} is not a torch module ({module!r})")
    out: dict[str, np.ndarray] = {}
    skip = set(state.get("_non_persistent_buffers_set") or ())
    for kind in ("_parameters", "_buffers"):
        for name, value in (state.get(kind) or {}).items():
            if value is not None and name not in skip:
                out[prefix + name] = np.asarray(value)
    for name, child in state["_modules"].items():
        if child is not None:
            out |= module_state_dict(child, f"{prefix}{name}.")
    return out


def read_model_state_dict(path: str | Path) -> tuple[str, collections.OrderedDict]:
    """(the model's class, its state_dict as numpy arrays) of a public ViNT / GNM training checkpoint."""
    path = Path(path)
    checkpoint = read_checkpoint_object(path)
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("model"), StandIn):
        kind = "a state_dict of tensors (NoMaD's format: `dcling convert` reads it)" if isinstance(checkpoint, dict) else type(checkpoint).__name__
        raise CheckpointReadError(f"{path}: expected a training checkpoint with the model object under 'model', found {kind}")
    model = checkpoint["model"]
    if model.torch_class == DATA_PARALLEL:
        model = (model.state or {}).get("_modules", {}).get("module")
        if not isinstance(model, StandIn):
            raise CheckpointReadError(f"{path}: a DataParallel wrapper without its module")
    try:
        return model.torch_class, collections.OrderedDict(module_state_dict(model))
    except ValueError as err:
        raise CheckpointReadError(f"{path}: {err}") from None
