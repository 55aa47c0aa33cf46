"""Loading and saving neural Lyapunov weights (the layout the paper's authors and LyZNet use).

A network is a list of ``(W, b)`` pairs: the hidden layers in order, then the final linear layer
with one output; a layer computes ``x @ W.T + b`` (W has shape (out, in)). On disk:

* ``.pt``: a state_dict with ``layers.K.weight``, ``layers.K.bias``, ``final_layer.weight``,
  ``final_layer.bias``, read with ``torch.load(..., weights_only=True)`` (no code runs), with
  metadata in a ``.json`` file beside it;
* ``.npz``: arrays ``W0, b0, W1, b1, ...``, the last pair being the output layer.

Shapes are checked against the declared architecture; a mismatch is a ModelError (E320-E324).
"""
from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from cvnl_lang.diagnostics import Diagnostic, ModelError, Span

Layers = list[tuple[np.ndarray, np.ndarray]]
_LAYER_KEY = re.compile(r"^layers\.(\d+)\.(weight|bias)$")
_NPZ_KEY = re.compile(r"^([Wb])(\d+)$")


def _error(code: str, msg: str, path: Path | None, span: Span | None = None, hint: str | None = None) -> ModelError:
    notes = (f"file: {path}",) if path is not None else ()
    return ModelError([Diagnostic(code, msg, span, notes=notes, hint=hint)])


def _atomic(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.name)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def state_dict_from_layers(layers: Layers) -> dict[str, Any]:
    import torch
    out: dict[str, Any] = {}
    for k, (w, b) in enumerate(layers[:-1]):
        out[f"layers.{k}.weight"] = torch.from_numpy(np.array(w, dtype=np.float32))
        out[f"layers.{k}.bias"] = torch.from_numpy(np.array(b, dtype=np.float32).reshape(-1))
    w, b = layers[-1]
    out["final_layer.weight"] = torch.from_numpy(np.array(w, dtype=np.float32))
    out["final_layer.bias"] = torch.from_numpy(np.array(b, dtype=np.float32).reshape(-1))
    return out


def save_weights(path_pt: Path, layers: Layers, meta: dict) -> None:
    """Write PATH.pt (state_dict, float32 as LyZNet does) and PATH.json (meta), both atomically."""
    import torch
    path_pt = Path(path_pt)
    _check_chain(layers, path_pt, None, None)
    state = state_dict_from_layers(layers)
    _atomic(path_pt, lambda tmp: torch.save(state, tmp))
    text = json.dumps(meta, indent=2, sort_keys=True, default=str) + "\n"
    _atomic(path_pt.with_suffix(".json"), lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def _layers_from_state_dict(state: dict, path: Path) -> Layers:
    hidden: dict[int, dict[str, np.ndarray]] = {}
    final: dict[str, np.ndarray] = {}
    for key, value in state.items():
        arr = np.asarray(value.detach().cpu().numpy() if hasattr(value, "detach") else value, dtype=np.float64)
        m = _LAYER_KEY.match(key)
        if m:
            hidden.setdefault(int(m.group(1)), {})[m.group(2)] = arr
        elif key in ("final_layer.weight", "final_layer.bias"):
            final[key.split(".")[1]] = arr
        else:
            raise _error("E321", f"unexpected key {key!r} in the weights state_dict", path,
                         hint="expected layers.K.weight, layers.K.bias, final_layer.weight, final_layer.bias")
    if sorted(hidden) != list(range(len(hidden))):
        raise _error("E321", f"hidden layers are not numbered 0..{len(hidden) - 1}: {sorted(hidden)}", path)
    layers = []
    for k in range(len(hidden)):
        if set(hidden[k]) != {"weight", "bias"}:
            raise _error("E321", f"layers.{k} needs both weight and bias", path)
        layers.append((hidden[k]["weight"], hidden[k]["bias"]))
    if set(final) != {"weight", "bias"}:
        raise _error("E321", "final_layer.weight and final_layer.bias are both required", path)
    layers.append((final["weight"], final["bias"]))
    return layers


def _layers_from_npz(path: Path) -> Layers:
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: np.asarray(f[k], dtype=np.float64) for k in f.files}
    idx: dict[int, dict[str, np.ndarray]] = {}
    for key, arr in arrays.items():
        m = _NPZ_KEY.match(key)
        if not m:
            raise _error("E321", f"unexpected array {key!r} in the .npz weights", path, hint="expected W0, b0, W1, b1, ...")
        idx.setdefault(int(m.group(2)), {})[m.group(1)] = arr
    if not idx or sorted(idx) != list(range(len(idx))):
        raise _error("E321", f"the .npz weights must hold W0, b0, ... W{len(idx) - 1}, b{len(idx) - 1} without gaps", path)
    out = []
    for k in range(len(idx)):
        if set(idx[k]) != {"W", "b"}:
            raise _error("E321", f"W{k} and b{k} are both required", path)
        out.append((idx[k]["W"], idx[k]["b"]))
    return out


def _check_chain(layers: Layers, path: Path, expected_hidden, input_dim, span: Span | None = None) -> Layers:
    if len(layers) < 2:
        raise _error("E322", f"a network needs at least one hidden layer and an output layer, found {len(layers)} layer(s)",
                     path, span)
    fixed: Layers = []
    prev = input_dim
    for k, (w, b) in enumerate(layers):
        w = np.asarray(w, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64).reshape(-1)
        label = "output layer" if k == len(layers) - 1 else f"hidden layer {k}"
        if w.ndim != 2:
            raise _error("E322", f"{label}: weight must be a matrix, has shape {tuple(w.shape)}", path, span)
        if b.shape[0] != w.shape[0]:
            raise _error("E322", f"{label}: bias has {b.shape[0]} entries for a weight of shape {tuple(w.shape)}",
                         path, span)
        if prev is not None and w.shape[1] != prev:
            raise _error("E323", f"{label}: weight of shape {tuple(w.shape)} takes {w.shape[1]} inputs, "
                                 f"but {prev} arrive" + (" (the subsystem's state dimension)" if k == 0 else ""),
                         path, span, hint="a layer computes x @ W.T + b, so W has shape (outputs, inputs)")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise _error("E324", f"{label}: weights contain inf or nan", path, span)
        fixed.append((w, b))
        prev = w.shape[0]
    if fixed[-1][0].shape[0] != 1:
        raise _error("E322", f"the output layer must have one output, has {fixed[-1][0].shape[0]}", path, span)
    found = [w.shape[0] for w, _ in fixed[:-1]]
    if expected_hidden is not None and found != list(expected_hidden):
        raise _error("E320", f"hidden layers {found} do not match the declared architecture {list(expected_hidden)}",
                     path, span, hint="train again, or declare the architecture the file holds")
    return fixed


def load_weights(path: Path, expected_hidden: list[int] | None = None, input_dim: int | None = None,
                 span: Span | None = None) -> Layers:
    """[(W, b), ...] (float64 arrays, last pair = output layer) from a .pt state_dict or a .npz."""
    path = Path(path)
    if not path.is_file():
        raise _error("E325", f"weights file {path} does not exist", None, span)
    suffix = path.suffix.lower()
    if suffix in (".pt", ".pth"):
        import torch
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # a corrupt or pickled-code file: torch refuses, we report it
            raise _error("E321", f"cannot read {path.name} as a weights-only state_dict: {type(e).__name__}: "
                                 f"{str(e).splitlines()[0] if str(e) else ''}", path, span)
        if not isinstance(state, dict):
            raise _error("E321", f"{path.name} holds a {type(state).__name__}, not a state_dict", path, span)
        layers = _layers_from_state_dict(state, path)
    elif suffix == ".npz":
        try:
            layers = _layers_from_npz(path)
        except ModelError:
            raise
        except Exception as e:
            raise _error("E321", f"cannot read {path.name} as .npz weights: {type(e).__name__}: {e}", path, span)
    else:
        raise _error("E321", f"weights file {path.name} must end in .pt or .npz", path, span)
    return _check_chain(layers, path, expected_hidden, input_dim, span)


def weights_for_subsystems(ir, weights_dir: Path) -> dict[str, Layers]:
    """DIR/<sub>.pt or DIR/<sub>.npz for every subsystem with a neural candidate (all errors at once)."""
    weights_dir = Path(weights_dir)
    out: dict[str, Layers] = {}
    diags: list[Diagnostic] = []
    for sub in ir.subsystems:
        spec = ir.lyapunov_for(sub.name, "neural")
        hidden = [int(h) for h in spec.settings.get("hidden", [])] if spec is not None else None
        span = spec.span if spec is not None else sub.span
        candidates = [weights_dir / f"{sub.name}.pt", weights_dir / f"{sub.name}.npz"]
        found = [p for p in candidates if p.is_file()]
        if not found:
            diags.append(Diagnostic("E325", f"no weights for {sub.name}: neither {candidates[0]} nor {candidates[1]} exists",
                                    span, hint="train with `cvnlc train`, or put <subsystem>.pt / .npz there"))
            continue
        try:
            layers = [load_weights(f, hidden or None, sub.dim, span) for f in found]
        except ModelError as e:
            diags.extend(e.diagnostics)
            continue
        # a run exports the nets it verified as OUT/weights/<S>.npz beside the trained .pt: the same
        # net twice is no conflict (verifying the run directory again must work); two nets are
        if len(layers) == 2 and not _same_layers(*layers):
            diags.append(Diagnostic("E326", f"both {found[0].name} and {found[1].name} exist for {sub.name} and "
                                            "hold different nets; keep one", span))
            continue
        out[sub.name] = layers[0]
    if diags:
        raise ModelError(diags)
    return out


def _same_layers(a: Layers, b: Layers) -> bool:
    return len(a) == len(b) and all(np.array_equal(np.asarray(wa, dtype=np.float64), np.asarray(wb, dtype=np.float64))
                                    and np.array_equal(np.asarray(ba, dtype=np.float64).reshape(-1),
                                                       np.asarray(bb, dtype=np.float64).reshape(-1))
                                    for (wa, ba), (wb, bb) in zip(a, b))


def read_meta(path_pt: Path) -> dict | None:
    """The JSON metadata beside a weights file, or None when absent or unreadable."""
    p = Path(path_pt).with_suffix(".json")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
