"""Weights I/O: the LyZNet state_dict layout, .npz, and shape diagnostics."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import torch

from cvnl_lang.diagnostics import ModelError
from cvnl_lang.train.weights import state_dict_from_layers, load_weights, read_meta, save_weights, weights_for_subsystems
from ir_fixtures import vdp10


def _layers(sizes, seed=0):
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=(b, a)), rng.normal(size=b)) for a, b in zip(sizes[:-1], sizes[1:])]


def _forward(layers, x):
    h = x
    for w, b in layers[:-1]:
        h = np.tanh(h @ w.T + b)
    w, b = layers[-1]
    return h @ w.T + b


def test_pt_round_trip_uses_lyznet_keys(tmp_path):
    layers = _layers([2, 30, 30, 1])
    save_weights(tmp_path / "S1.pt", layers, {"hash": "abc"})
    state = torch.load(tmp_path / "S1.pt", weights_only=True)
    assert list(state) == ["layers.0.weight", "layers.0.bias", "layers.1.weight", "layers.1.bias",
                           "final_layer.weight", "final_layer.bias"]
    assert tuple(state["layers.0.weight"].shape) == (30, 2)
    back = load_weights(tmp_path / "S1.pt", [30, 30], 2)
    x = np.array([[0.3, -1.2], [2.0, 4.0]])
    assert np.allclose(_forward(back, x), _forward(layers, x), atol=1e-4)  # float32 on disk
    assert read_meta(tmp_path / "S1.pt") == {"hash": "abc"}


def test_npz_and_module_agree(tmp_path):
    layers = _layers([2, 20, 20, 1], seed=1)
    np.savez(tmp_path / "S2.npz", **{f"{n}{k}": a for k, (w, b) in enumerate(layers) for n, a in (("W", w), ("b", b))})
    back = load_weights(tmp_path / "S2.npz", [20, 20], 2)
    assert all(np.array_equal(w, w2) and np.array_equal(b, b2) for (w, b), (w2, b2) in zip(layers, back))


@pytest.mark.parametrize("sizes,hidden,dim,code,fragment", [
    ([2, 20, 20, 1], [30, 30], 2, "E320", "do not match the declared architecture [30, 30]"),
    ([3, 30, 30, 1], [30, 30], 2, "E323", "takes 3 inputs, but 2 arrive"),
    ([2, 30, 30, 2], [30, 30], 2, "E322", "must have one output"),
    ([2, 10, 10, 10, 1], [30, 30], 2, "E320", "hidden layers [10, 10, 10]"),
])
def test_shape_mismatch_diagnostics(tmp_path, sizes, hidden, dim, code, fragment):
    torch.save(state_dict_from_layers(_layers(sizes)), tmp_path / "S.pt")  # save_weights would refuse some
    with pytest.raises(ModelError) as e:
        load_weights(tmp_path / "S.pt", hidden, dim)
    d = e.value.diagnostics[0]
    assert d.code == code and fragment in d.message, d.message


def test_inconsistent_chain_and_bad_files(tmp_path):
    layers = _layers([2, 5, 1])
    np.savez(tmp_path / "gap.npz", W0=layers[0][0], b0=layers[0][1], W2=layers[1][0], b2=layers[1][1])
    with pytest.raises(ModelError) as e:
        load_weights(tmp_path / "gap.npz")
    assert e.value.diagnostics[0].code == "E321"
    np.savez(tmp_path / "bias.npz", W0=layers[0][0], b0=np.zeros(4), W1=layers[1][0], b1=layers[1][1])
    with pytest.raises(ModelError) as e:
        load_weights(tmp_path / "bias.npz")
    assert e.value.diagnostics[0].code == "E322" and "bias has 4 entries" in e.value.diagnostics[0].message
    torch.save({"layers.0.weight": torch.zeros(5, 2), "extra": torch.zeros(1)}, tmp_path / "keys.pt")
    with pytest.raises(ModelError) as e:
        load_weights(tmp_path / "keys.pt")
    assert e.value.diagnostics[0].code == "E321" and "'extra'" in e.value.diagnostics[0].message

    # An arbitrary pickled object: weights_only loading must refuse it, never unpickle it.
    torch.save({"layers.0.weight": Fraction(1, 3)}, tmp_path / "code.pt")
    with pytest.raises(ModelError) as e:
        load_weights(tmp_path / "code.pt")
    assert e.value.diagnostics[0].code == "E321"
    with pytest.raises(ModelError) as e:
        load_weights(tmp_path / "nothing.pt")
    assert e.value.diagnostics[0].code == "E325"


def test_weights_for_subsystems_reports_every_problem(tmp_path):
    ir = vdp10(3)
    for i in range(1, 11):
        if i in (3, 7):
            continue
        sizes = [2, 20, 20, 1] if i == 5 else [2, 30, 30, 1]
        save_weights(tmp_path / f"S{i}.pt", _layers(sizes, seed=i), {})
    with pytest.raises(ModelError) as e:
        weights_for_subsystems(ir, tmp_path)
    codes = sorted((d.code, d.message.split(":")[0]) for d in e.value.diagnostics)
    assert [c for c, _ in codes].count("E325") == 2 and [c for c, _ in codes].count("E320") == 1
    save_weights(tmp_path / "S5.pt", _layers([2, 30, 30, 1]), {})
    for i in (3, 7):
        layers = _layers([2, 30, 30, 1], seed=i)
        np.savez(tmp_path / f"S{i}.npz", **{f"{n}{k}": a for k, (w, b) in enumerate(layers)
                                           for n, a in (("W", w), ("b", b))})
    got = weights_for_subsystems(ir, tmp_path)
    assert sorted(got) == sorted(f"S{i}" for i in range(1, 11))
    assert got["S3"][0][0].shape == (30, 2)


def test_a_net_both_as_pt_and_as_the_runs_npz_export_is_no_conflict(tmp_path):
    """A run writes OUT/weights/<S>.npz beside the trained <S>.pt (the same net): verifying the run
    directory again reads them; two different nets under one name stay an error (E326)."""
    ir = vdp10(3)
    for i, sub in enumerate(ir.subsystems):
        layers = _layers([2, 30, 30, 1], seed=i)
        save_weights(tmp_path / f"{sub.name}.pt", layers, {"hash": "h"})
        as_float32 = [(np.float32(w), np.float32(b)) for w, b in layers]  # what the .pt holds
        np.savez(tmp_path / f"{sub.name}.npz", **{f"{k}{j}": a for j, (w, b) in enumerate(as_float32)
                                                   for k, a in (("W", w), ("b", b))})
    loaded = weights_for_subsystems(ir, tmp_path)
    assert sorted(loaded) == sorted(s.name for s in ir.subsystems)
    other = _layers([2, 30, 30, 1], seed=99)
    np.savez(tmp_path / "S3.npz", **{f"{k}{j}": a for j, (w, b) in enumerate(other) for k, a in (("W", w), ("b", b))})
    with pytest.raises(ModelError) as err:
        weights_for_subsystems(ir, tmp_path)
    assert [d.code for d in err.value.diagnostics] == ["E326"] and "S3" in err.value.diagnostics[0].message
