"""Files in the public ViNT / GNM checkpoint format, written with real torch: `torch.save` of the training loop's
dict, whose "model" is an object of the public class. The class is a stand-in registered in sys.modules only while
the file is written, so the public code is not needed to write the file and is not there when it is read."""

from __future__ import annotations

import sys
import types

import numpy as np
import torch

PUBLIC_CLASSES = {"vint": ("vint_train.models.vint.vint", "ViNT"), "gnm": ("vint_train.models.gnm.gnm", "GNM")}


def public_model(state: dict[str, np.ndarray], model: str, extra_attributes: dict | None = None):
    """(the stand-in module that defines the public class, an object of it whose state_dict is `state`;
    submodules are plain nn.Modules, floating tensors other than running statistics parameters). `extra_attributes`
    are set on the model object (what a crafted file hides there)."""
    module_name, class_name = PUBLIC_CLASSES[model]
    module = types.ModuleType(module_name)
    model_class = type(class_name, (torch.nn.Module,), {"__module__": module_name})
    setattr(module, class_name, model_class)
    obj = model_class()
    for key, value in state.items():
        *path, leaf = key.split(".")
        node = obj
        for name in path:
            if name not in node._modules:
                node.add_module(name, torch.nn.Module())
            node = node._modules[name]
        tensor = torch.from_numpy(np.array(value))
        if tensor.is_floating_point() and "running_" not in leaf:
            node.register_parameter(leaf, torch.nn.Parameter(tensor))
        else:
            node.register_buffer(leaf, tensor)
    for name, value in (extra_attributes or {}).items():
        setattr(obj, name, value)
    return module, obj


def save_public_checkpoint(path, state: dict[str, np.ndarray], model: str, data_parallel: bool = False,
                           extra_attributes: dict | None = None) -> dict[str, np.ndarray]:
    """Write the checkpoint the public training loop writes after one step (at learning rate 0, so that the weights
    are `state`); -> the model's state_dict as saved."""
    module, obj = public_model(state, model, extra_attributes)
    module_name = PUBLIC_CLASSES[model][0]
    packages = [module_name.rsplit(".", i)[0] for i in range(module_name.count(".") + 1)]  # the module, then its parents
    sys.modules |= {name: module if name == module_name else types.ModuleType(name) for name in packages}
    try:
        optimizer = torch.optim.Adam(obj.parameters(), lr=0.0)  # the weights stay `state`
        sum(p.sum() for p in obj.parameters()).backward()
        optimizer.step()  # the optimiser's state holds tensors too
        saved = torch.nn.DataParallel(obj) if data_parallel else obj
        torch.save({"epoch": 3, "model": saved, "optimizer": optimizer, "avg_total_test_loss": np.float64(1.5),
                    "scheduler": None}, path)
        return {k: v.detach().numpy().copy() for k, v in obj.state_dict().items()}
    finally:
        for name in packages:
            del sys.modules[name]
