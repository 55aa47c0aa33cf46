"""The training data near the box faces: a trajectory that leaves the domain box counts as outside
the region (a certified set lies in the box and is invariant), and where the region of attraction
reaches past the faces, Zubov's integrand grows near them ("auto" face barrier). The generated
script's functions are imported and called directly (no training)."""
from __future__ import annotations

import importlib.util
import math

import pytest
import torch

from cvnl_lang.compiler.backends.training.emit import emit_training_scripts
from cvnl_lang.compiler.backends.training.presets import resolve
from cvnl_lang.compiler.load import load_ir
from cvnl_lang.diagnostics import ModelError

def _model(name: str, states: str, ders: str) -> str:
    """A one-subsystem network with a small fast-preset neural candidate."""
    return (f"network {name} {{\n  subsystem S {{\n{states}{ders}  }}\n"
            "  lyapunov neural { hidden = [4, 4]  preset = fast }\n}\n")


# A damped rotation: x' = -0.1 x - y, y' = x - 0.1 y. Every trajectory spirals into the origin at
# radius r exp(-0.1 t), so from (0.9, 0) it reaches |y| ~ 0.8 > 0.5 within a quarter turn: it leaves
# the box [-1, 1] x [-0.5, 0.5] and still settles. From (0.2, 0) it stays within radius 0.2.
SPIRAL = _model("spiral", "    state x in [-1, 1]\n    state y in [-0.5, 0.5]\n",
                "    der x = -0.1 * x - y\n    der y = x - 0.1 * y\n")
# reversed Van der Pol (mu = 1.25) on the paper's box, which holds its region of attraction
VDP = _model("vdp", "    state x1 in [-2.5, 2.5]\n    state x2 in [-5.5, 5.5]\n",
             "    der x1 = -x2\n    der x2 = x1 - 1.25 * (1 - x1^2) * x2\n")
# a slow and a five times faster decay
DECAY = _model("decay", "    state x in [-1, 1]\n    state y in [-1, 1]\n", "    der x = -x\n    der y = -5 * y\n")


def _script(tmp_path, text, name):
    model = tmp_path / f"{name}.net"
    model.write_text(text)
    job = emit_training_scripts(load_ir(model), tmp_path / name)[0]
    spec = importlib.util.spec_from_file_location(f"cvnl_train_{name}", job.script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.SETTINGS.update(data=300, holdout_data=300, data_horizon="60", data_dt="0.02")
    return module


def test_leaving_the_box_is_outside_and_counts_as_crossed(tmp_path):
    s = _script(tmp_path, SPIRAL, "spiral")
    _, p = s.linearisation()
    points = torch.tensor([[0.9, 0.0], [0.2, 0.0]], dtype=torch.float64)
    s.SETTINGS["face_barrier"] = "0"
    w, crossed = s.integrate(points, p)
    assert w[0] == 1.0 and crossed.tolist() == [True, False]
    # W_hat = tanh(alpha int |x|^2 dt) = tanh(alpha r^2 / 0.2) along the spiral of radius r e^{-0.1 t}
    assert float(w[1]) == pytest.approx(math.tanh(0.1 * 0.04 / 0.2), rel=1e-6)
    s.SETTINGS["data_exit"] = "far"   # the old rule: only divergence is outside
    w_far, _ = s.integrate(points, p)
    assert float(w_far[0]) == pytest.approx(math.tanh(0.1 * 0.81 / 0.2), rel=1e-6)
    assert float(w_far[1]) == float(w[1])


def test_the_face_term_is_zero_inside_and_grows_to_the_faces(tmp_path):
    s = _script(tmp_path, SPIRAL, "spiral")
    s.SETTINGS.update(face_barrier="100", face_layer="0.1")
    x = torch.tensor([[0.0, 0.0], [0.89, 0.44], [0.95, 0.0], [1.0, 0.0], [0.0, -0.5]], dtype=torch.float64)
    cost = s.running_cost(x, s.vector_field(x)) - (x * x).sum(dim=1)
    assert cost[0] == 0 and cost[1] == 0          # inside the outer tenth of both half-widths
    # 100 t^2 |f_k| / (0.1 half-width_k): at (0.95, 0) t_x = 1/2 and |x'| = 0.095 (half-width 1);
    # at (1, 0) t_x = 1, |x'| = 0.1; at (0, -0.5) t_y = 1, |y'| = 0.05 (half-width 0.5)
    assert float(cost[2]) == pytest.approx(100 * 0.25 * 0.095 / 0.1)
    assert float(cost[3]) == pytest.approx(100 * 0.1 / 0.1)
    assert float(cost[4]) == pytest.approx(100 * 0.05 / 0.05)
    s.SETTINGS["face_barrier"] = "0"
    assert torch.equal(s.running_cost(x, s.vector_field(x)), (x * x).sum(dim=1))


def test_the_face_term_adds_a_third_of_its_weight_along_a_crossing_however_fast(tmp_path):
    """Divided by the crossing time, the face term's integral along a trajectory that crosses the
    layer is face_barrier / 3 (int_0^1 t^2 dt), for the slow x and the five times faster y alike."""
    s = _script(tmp_path, DECAY, "decay")
    s.SETTINGS.update(face_barrier="30", face_layer="0.1")
    for start in ([1.0, 0.0], [0.0, 1.0]):
        x, total, dt = torch.tensor([start], dtype=torch.float64), 0.0, 1e-4
        for _ in range(20000):
            k1 = s.vector_field(x)
            x_next = x + dt * k1
            total += dt * (float(s.face_cost(x, k1)) + float(s.face_cost(x_next, s.vector_field(x_next)))) / 2
            x = x_next
        assert total == pytest.approx(30 / 3, rel=1e-2)


def test_auto_turns_the_face_term_on_only_where_the_region_reaches_past_the_faces(tmp_path):
    for d in ("cache_s", "cache_v"):
        (tmp_path / d).mkdir()
    spiral = _script(tmp_path, SPIRAL, "spiral")
    assert spiral.SETTINGS["face_barrier"] == "auto"
    share = spiral.resolve_face_barrier(spiral.linearisation()[1], str(tmp_path / "cache_s"))
    assert share > 0.1 and spiral.SETTINGS["face_barrier"] == spiral.SETTINGS["face_barrier_auto"]
    # reversed Van der Pol: its region of attraction (inside the limit cycle) lies in the box
    vdp = _script(tmp_path, VDP, "vdp")
    share = vdp.resolve_face_barrier(vdp.linearisation()[1], str(tmp_path / "cache_v"))
    assert share == 0 and vdp.SETTINGS["face_barrier"] == "0"
    # a weight given by the model is kept as it is
    vdp.SETTINGS["face_barrier"] = "7"
    assert vdp.resolve_face_barrier(vdp.linearisation()[1], str(tmp_path / "cache_v")) is None
    assert vdp.SETTINGS["face_barrier"] == "7"


@pytest.mark.parametrize("key,value", [("face_barrier", "strong"), ("face_barrier", "-1"), ("data_exit", "never")])
def test_bad_face_settings_are_diagnosed(key, value):
    settings = {"hidden": [4, 4], "preset": "fast", "training": {"fast": {key: value}}}
    with pytest.raises(ModelError) as e:
        resolve(settings)
    assert e.value.diagnostics[0].code == "E311" and key in e.value.diagnostics[0].message


@pytest.mark.parametrize("text,weight", [("off", "0"), ("auto", "auto"), ("50", "50.0"), (None, "auto")])
def test_the_model_sets_the_face_term(tmp_path, text, weight):
    model = tmp_path / "m.net"
    faces = f"faces = {text}; " if text else ""
    model.write_text(SPIRAL.replace("preset = fast }", f"preset = fast  zubov {{ {faces}alpha = 0.1 }} }}"))
    spec = load_ir(model).lyapunov_for("S", "neural")
    assert resolve(spec.settings, spec.span)["training"]["face_barrier"] == weight


def test_a_negative_face_weight_is_a_diagnostic(tmp_path):
    model = tmp_path / "m.net"
    model.write_text(SPIRAL.replace("preset = fast }", "preset = fast  zubov { faces = -1 } }"))
    with pytest.raises(ModelError) as e:
        load_ir(model)
    assert e.value.diagnostics[0].code == "E305" and "faces" in e.value.diagnostics[0].message


def test_a_three_state_subsystem_gets_the_face_term_too(tmp_path):
    """Nothing is two-dimensional: the spiral with a third, decaying state z' = -2 z."""
    spiral3 = _model("spiral3", "    state x in [-1, 1]\n    state y in [-0.5, 0.5]\n    state z in [-1, 1]\n",
                     "    der x = -0.1 * x - y\n    der y = x - 0.1 * y\n    der z = -2 * z\n")
    s = _script(tmp_path, spiral3, "spiral3")
    (tmp_path / "cache").mkdir()
    assert s.resolve_face_barrier(s.linearisation()[1], str(tmp_path / "cache")) > 0.1
    x = torch.tensor([[0.0, 0.0, 0.95], [0.0, 0.0, 0.5]], dtype=torch.float64)
    cost = s.face_cost(x, s.vector_field(x))
    assert float(cost[0]) == pytest.approx(50 * 0.25 * 1.9 / 0.1) and float(cost[1]) == 0
