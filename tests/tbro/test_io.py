"""Checkpoints load with weights_only=True: plain data round-trips, pickled objects are refused."""

import collections

import numpy as np
import pytest
import torch

from tbro.io import atomic_torch_save, load_checkpoint


def test_checkpoint_with_numpy_values_round_trips(tmp_path):
    obj = {"rng": torch.get_rng_state(), "best": np.float64(1.5), "hist": [{"loss": np.float32(2)}],
           "arr": np.arange(3), "cfg": {"seeds": (0, 1), "name": "x"}}
    path = atomic_torch_save(obj, tmp_path / "ck.pt")
    back = load_checkpoint(path)
    assert back["best"] == 1.5 and isinstance(back["best"], float)
    assert back["hist"][0]["loss"] == 2.0 and torch.equal(back["arr"], torch.arange(3))
    assert back["cfg"] == {"seeds": (0, 1), "name": "x"}
    assert torch.equal(back["rng"], obj["rng"])


def test_checkpoint_carrying_a_pickled_object_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"model": {}, "payload": collections.OrderedDict, "obj": object()}, path)
    with pytest.raises(ValueError, match="pickled objects"):
        load_checkpoint(path)
