"""Training settings: the two presets and how a `.net`'s neural block resolves against them.

Resolution (the effective settings are written into each script and into its weights' metadata):

* The preset is ``settings["preset"]`` or ``settings["training"]["preset"]`` (or a command-line
  override); when none is named it is ``"fast"``.
* ``"paper"`` reproduces Section IV-A of the paper: a fixed set of uniform collocation points,
  minibatch Adam at a constant rate. Every key of the model's ``training`` block overrides the
  preset, so a `.net` that writes the paper's numbers (300,000 points, batch 32, 20 epochs,
  lr 1e-3, 3,000 data points) gets exactly them.
* ``"fast"`` is this project's default: fresh uniform points every epoch, large batches, Adam with
  a cosine-decaying rate, the residual weighted by 1/(|x|^2 + 0.25) so that it is fitted
  relatively near the origin (where the sign of grad W . f is decided by O(|x|^2) terms), then an
  L-BFGS polish (1500 iterations on 8,192 points). A one-sided hinge on the decrease,
  grad W . f <= -0.8 Psi (1 - W) (which the exact solution meets), is added to the residual: the
  certificate fails where a fitting error flips the sign of grad W . f near the region's boundary,
  and on vdp10 the hinge raised the certified area of the weakest subsystems by 0.4-0.5. Two
  restarts from independent initialisations (run side by side with ``--workers 2``); the one whose
  grid-estimated isolated certified region is larger is kept (on vdp10 the certified area varies
  by several percent between seeds, more than between the settings tried). Instances of one
  template after the first start from a trained neighbour and are fine-tuned for ``warm_epochs``
  (15) epochs, ``warm_lbfgs_steps`` (500) L-BFGS steps, one restart (amortise.py): on vdp10 a
  fine-tuning from the mu = 1.25 net reached the grid-estimated area of independent training at a
  fifth of its CPU time. The paper preset trains every instance from scratch. Its budget keys
  (collocation, batch, epochs, lr, data) belong to that method, so the model's paper-style budget
  keys do not apply to it and are listed under ``"ignored"``; ``seed``, ``restarts`` and anything
  under ``training.fast`` do apply.
* Command-line overrides (``--epochs/--collocation/--data``) win over everything: they are for
  smoke runs and change the job's identity for skip-by-hash.
"""
from __future__ import annotations

import copy
from typing import Any

from cvnl_lang.diagnostics import Diagnostic, ModelError, Span

# Shared by both presets: data generation and the boundary condition near the origin.
_COMMON: dict[str, Any] = {
    "seed": 0,
    "optimizer": "adam",
    "data_horizon": "40",        # T of the forward integration; the tail beyond T uses x(T)' P x(T)
    "data_dt": "0.01",           # RK4 step
    "divergence_factor": "100",  # diverged when |x| > factor * (largest box half-width)
    # "box": a trajectory that leaves the domain box counts as diverged (W_hat = 1), since a certified
    # sublevel set is invariant and inside the box; "far": only |x| > divergence_factor * half-width.
    "data_exit": "box",
    # Zubov's integrand grows near the box faces (the script's running_cost): "auto" = face_barrier_auto
    # where more than face_barrier_share of the training trajectories settle only after leaving the
    # box, else 0; or a weight (0: off).
    "face_barrier": "auto",
    "face_barrier_auto": "50",
    "face_barrier_share": "0.005",
    "face_layer": "0.1",         # ... across this outer fraction of each half-width
    "boundary_fraction": "0.1",  # boundary points lie in the box scaled by this factor around 0
    "boundary_margin": "0.1",    # c1 = (1 - m) lambda_min(P), c2 = (1 + m) lambda_max(P)
    "holdout_data": 1000,        # held-out trajectories for the reported data MSE
    "holdout_collocation": 20000,
    "loss_weights": {"residual": "1", "boundary": "1", "data": "1"},
    "residual_origin_weight": "0",  # rho > 0: residual weighted by 1/(|x|^2 + rho) (fast preset)
    "restarts": 1,               # trainings from independent initialisations; the best is kept
    "score_floor": "0.05",       # ... by a grid estimate of the certified region, ignoring W below this
    "hinge_weight": "0",         # > 0: penalise grad W . f > -kappa Psi (1 - W) (fast preset)
    "hinge_kappa": "0.8",
    # Warm starts (amortise.py): an instance of a template starts from a trained neighbour's net and
    # is fine-tuned with these in place of epochs / lr / lbfgs_steps / restarts; 0 epochs: off.
    "warm_epochs": 0,
    "warm_lr": "1e-3",
    "warm_lbfgs_steps": 500,
    "warm_restarts": 1,
}

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {**_COMMON, "collocation": 300000, "data": 3000, "epochs": 20, "lr": "1e-3", "batch": 32,
              "data_batch": 32, "boundary_batch": 32, "sampling": "fixed", "schedule": "constant",
              "lr_final": "1e-3", "lbfgs_steps": 0, "lbfgs_points": 0},
    "fast": {**_COMMON, "collocation": 32768, "data": 3000, "epochs": 60, "lr": "3e-3", "batch": 1024,
             "data_batch": 0, "boundary_batch": 256, "sampling": "resample", "schedule": "cosine",
             "lr_final": "1e-5", "lbfgs_steps": 1500, "lbfgs_points": 8192, "residual_origin_weight": "0.25",
             "restarts": 2, "hinge_weight": "30", "warm_epochs": 15},
}
# data_batch 0 = the whole data set in every step.

OVERRIDABLE = ("epochs", "collocation", "data")
DATA_EXITS = ("box", "far")
ACTIVATIONS = ("tanh",)
PSI_FORMS = {"alpha * (1 + W) * norm2(x)": "alpha_one_plus_w", "alpha * norm2(x)": "alpha",
             "alpha_one_plus_w": "alpha_one_plus_w", "alpha": "alpha"}


def _err(code: str, msg: str, span: Span | None, hint: str | None = None) -> ModelError:
    return ModelError([Diagnostic(code, msg, span, hint=hint)])


def resolve(settings: dict[str, Any], span: Span | None = None, *, preset: str | None = None,
            overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The effective, fully explicit training settings for one neural candidate."""
    training = dict(settings.get("training") or {})
    name = preset or settings.get("preset") or training.pop("preset", None) or "fast"
    training.pop("preset", None)
    if name not in PRESETS:
        raise _err("E316", f"unknown training preset {name!r}", span, hint="use \"paper\" or \"fast\"")
    eff = copy.deepcopy(PRESETS[name])
    ignored: list[str] = []
    fast_extra = training.pop("fast", None) or {}
    for key, value in sorted(training.items()):
        if key not in eff:
            raise _err("E311", f"unknown training setting {key!r}", span,
                       hint="known: " + ", ".join(sorted(eff)))
        if name == "fast" and key not in ("seed", "restarts"):
            ignored.append(key)
            continue
        eff[key] = value
    if name == "fast":
        for key, value in sorted(dict(fast_extra).items()):
            if key not in eff:
                raise _err("E311", f"unknown training setting fast.{key}", span)
            eff[key] = value
    for key, value in sorted((overrides or {}).items()):
        if value is None:
            continue
        if key not in OVERRIDABLE:
            raise _err("E311", f"training override {key!r} is not one of {', '.join(OVERRIDABLE)}", span)
        eff[key] = int(value)
    hidden = [int(h) for h in settings.get("hidden", [30, 30])]
    if not hidden or any(h <= 0 for h in hidden):
        raise _err("E312", f"hidden layer sizes must be positive, got {hidden}", span)
    activation = str(settings.get("activation", "tanh"))
    if activation not in ACTIVATIONS:
        raise _err("E313", f"activation {activation!r} is not supported by the training back end", span,
                   hint="use tanh")
    zubov = dict(settings.get("zubov") or {})
    # The front end classifies psi itself (psi_kind); the text form is accepted for hand-built IR.
    kind = zubov.get("psi_kind")
    psi = PSI_FORMS.get(str(kind).lower()) if kind is not None else \
        PSI_FORMS.get(str(zubov.get("psi", "alpha * (1 + W) * norm2(x)")))
    if psi is None:
        raise _err("E314", f"Zubov psi {zubov.get('psi')!r} is not one of the paper's two forms", span,
                   hint="alpha * (1 + W) * norm2(x)  or  alpha * norm2(x)")
    if eff["data_exit"] not in DATA_EXITS:
        raise _err("E311", f"training setting data_exit must be one of {', '.join(DATA_EXITS)}, got "
                   f"{eff['data_exit']!r}", span)
    if zubov.get("faces") is not None:   # `zubov { faces = auto | off | WEIGHT }` applies to both presets
        eff["face_barrier"] = str(zubov["faces"])
    barrier = str(eff["face_barrier"])
    try:
        barrier_ok = barrier == "auto" or float(barrier) >= 0
    except ValueError:
        barrier_ok = False
    if not barrier_ok:
        raise _err("E311", f"training setting face_barrier must be \"auto\" or a weight >= 0, got {barrier!r}", span)
    for key in ("epochs", "collocation", "data", "batch"):
        if int(eff[key]) <= 0:
            raise _err("E311", f"training setting {key} must be positive, got {eff[key]}", span)
    return {"preset": name, "hidden": hidden, "activation": activation,
            "zubov": {"alpha": str(zubov.get("alpha", "0.1")), "psi": psi},
            "training": eff, "ignored": ignored}
