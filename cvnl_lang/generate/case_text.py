"""`.net` text of a ClassicalModel: the post-fault model and one fault-on model per fault.

Every sine term K (sin(x + a) - sin a) is written expanded, K cos a sin x + K sin a (cos x - 1), and
every cosine term K (cos(x + a) - cos a) as K cos a (cos x - 1) - K sin a sin x: each term is 0 at the
origin and the linearisation there has rational (decimal) entries, as the exact Lyapunov steps need.
A pair's coefficients are rounded once and written in both directions (the mirror of i <- j has the
same K cos a and the opposite K sin a), so the two couplings stay the two sides of one potential
exactly; each side is divided by its own machine's inertia, written as the parameter M<bus>.
"""
from __future__ import annotations

import math
import textwrap
from decimal import Decimal

import numpy as np

from .classical import ClassicalModel, SwingNetwork, largest_terms
from .text import canonical

SIGNIFICANT = 8
DELTA_MAX = Decimal("1.5")
# pairs of the reduced network weaker than this, relative to its largest entry, are no connection
# (a grounded bus can split the network); their terms are left out
NEGLIGIBLE = 1e-9


def dec(x: float) -> Decimal:
    """x to SIGNIFICANT significant digits, as an exact Decimal (0 for 0)."""
    if x == 0 or not math.isfinite(x):
        if not math.isfinite(x):
            raise ValueError(f"not a finite number: {x}")
        return Decimal(0)
    return Decimal(f"{x:.{SIGNIFICANT - 1}e}").normalize()


def text_of(d: Decimal) -> str:
    s = format(d, "f")
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def linear_combination(terms: list[tuple[Decimal, str]]) -> str:
    """'a * X + b * Y - c * Z' of the non-zero terms ('0' when none)."""
    out = []
    for coef, expr in terms:
        if coef == 0:
            continue
        sign = "-" if coef < 0 else "+"
        body = f"{text_of(abs(coef))} * {expr}"
        out.append((sign, body))
    if not out:
        return "0"
    first_sign, first = out[0]
    text = ("-" if first_sign == "-" else "") + first
    return text + "".join(f" {s} {b}" for s, b in out[1:])


def _pair_terms(k_b: float, k_g: float, angle: float, keep: bool):
    """Rounded (K cos a, K sin a, K_G cos a, K_G sin a) of one direction of a pair."""
    return (dec(k_b * math.cos(angle)), dec(k_b * math.sin(angle)),
            dec(k_g * math.cos(angle)) if keep else Decimal(0), dec(k_g * math.sin(angle)) if keep else Decimal(0))


def _sine_cosine_terms(c, s, gc, gs, x: str) -> list[tuple[Decimal, str]]:
    """K (sin(x + a) - sin a) - K_G (cos(x + a) - cos a), expanded in sin(x) and cos(x) - 1."""
    return [(c, f"sin({x})"), (s, f"(cos({x}) - 1)"), (-gc, f"(cos({x}) - 1)"), (gs, f"sin({x})")]


def _wrapped(header: list[str], width: int = 108) -> list[str]:
    """Header lines broken at `width`, continuation lines indented under their line."""
    out = []
    for line in header:
        indent = " " * (len(line) - len(line.lstrip()) + 2)
        out += textwrap.wrap(line, width, subsequent_indent=indent, break_on_hyphens=False) or [""]
    return out


class CaseText:
    """The texts of one model: `main()` and `fault(bus)`; names and header facts shared."""

    def __init__(self, model: ClassicalModel, name: str, command: str, damping: Decimal):
        self.model, self.name, self.command, self.damping = model, name, command, damping
        self.keep = model.conductances == "keep"
        self.mods = model.machines[:-1]
        self.inertia = {m.name: dec(model.inertia(m.h)) for m in model.machines}
        self.omega_max = self._omega_max()

    # ------------------------------------------------------------------ numbers of the model
    def _angles(self) -> np.ndarray:
        return np.angle(np.array([m.emf for m in self.model.machines]))

    def _k(self, net: SwingNetwork):
        """(K_B, K_G): |E_i||E_j| B_ij and |E_i||E_j| G_ij, zeroed where the pair is no connection."""
        mag = np.abs(np.array([m.emf for m in self.model.machines]))
        y = net.y_red.copy()
        off = ~np.eye(y.shape[0], dtype=bool)
        scale = float(np.max(np.abs(y[off]))) if off.any() else 0.0
        y[np.abs(y) < NEGLIGIBLE * scale] = 0
        outer = np.outer(mag, mag)
        return outer * y.imag, outer * y.real

    def _omega_max(self) -> int:
        k_b, _ = self._k(self.model.prefault)
        need = 0.0
        for i, m in enumerate(self.mods):
            lines = sum(abs(k_b[i, j]) for j in range(len(self.model.machines)) if j != i)
            need = max(need, math.sqrt(2 * lines * (1 - math.cos(float(DELTA_MAX))) / self.model.inertia(m.h)))
        return max(1, math.ceil(need))

    # ------------------------------------------------------------------ the texts
    def main(self, fault_files: list[str]) -> str:
        return self._model_text(self.model.prefault, self._main_header(fault_files), fault_on=False,
                                fault_files=fault_files)

    def fault(self, bus: int) -> str:
        return self._model_text(self.model.faults[bus], self._fault_header(bus), fault_on=True,
                                name=f"{self.name}_fault_bus{bus}")

    def _model_text(self, net: SwingNetwork, header: list[str], fault_on: bool, name: str | None = None,
                    fault_files: list[str] | None = None) -> str:
        model, ref = self.model, len(self.model.machines) - 1
        k_b, k_g = self._k(net)
        ang = self._angles()
        lines = [f"network {name or self.name} {{",
                 f"  param damping = {text_of(self.damping)}  # D_i / M_i in 1/s",
                 *[f"  param M{m.bus} = {text_of(self.inertia[m.name])}  # 2 H / (2 pi f), H = {m.h} s"
                   for m in self.mods], ""]
        for i, m in enumerate(self.mods):
            c, s, gc, gs = _pair_terms(k_b[i, ref], k_g[i, ref], ang[i] - ang[ref], self.keep)
            # -P_e,i0 = -K sin(delta_i - delta_0) - K_G cos(delta_i - delta_0), delta_i - delta_0 = delta + a_i0:
            # the subsystem's equation has -(K (sin(x + a) - sin a) + K_G (cos(x + a) - cos a))
            own = linear_combination(_sine_cosine_terms(c, s, -gc, -gs, "delta"))
            acc = dec(float(net.accelerating[i])) if fault_on else Decimal(0)
            rhs = f"{text_of(acc)} / M{m.bus} - damping * omega" if acc != 0 else "-damping * omega"
            if own != "0":
                rhs += f" - ({own}) / M{m.bus}"
            lines += [f"  subsystem {m.name} {{  # bus {m.bus}: H = {m.h} s, x'_d = {m.xd} pu, "
                      f"|E| = {text_of(dec(abs(m.emf)))} pu, P_g = {text_of(dec(m.p))} pu",
                      f"    state delta in [-{DELTA_MAX}, {DELTA_MAX}]",
                      f"    state omega in [-{self.omega_max}, {self.omega_max}]",
                      "    der delta = omega",
                      f"    der omega = {rhs}",
                      "  }"]
        lines.append("")
        theta = "source.delta - target.delta"
        for i, a in enumerate(self.mods):
            for j in range(i + 1, len(self.mods)):
                b = self.mods[j]
                if k_b[i, j] == 0 and (not self.keep or k_g[i, j] == 0):
                    continue
                # i <- j: K (sin(theta + a_ji) - sin a_ji) with a_ji = delta*_j - delta*_i; j <- i mirrors it
                c, s, gc, gs = _pair_terms(k_b[i, j], k_g[i, j], ang[j] - ang[i], self.keep)
                into_a = linear_combination(_sine_cosine_terms(c, s, gc, gs, theta))
                into_b = linear_combination(_sine_cosine_terms(c, -s, gc, -gs, theta))
                lines.append(f"  coupling {a.name} <- {b.name}: der omega += ({into_a}) / M{a.bus}")
                lines.append(f"  coupling {b.name} <- {a.name}: der omega += ({into_b}) / M{b.bus}")
        lines.append("")
        if fault_on:
            lines += ["  verify { system = fault_on }", "}"]
        else:
            faults = [f'    faults = "{", ".join(fault_files)}"'] if fault_files else []
            lines += ["  lyapunov quadratic { Q = identity }",
                      "  verify {", "    solver = builtin", "    steps = [local, reach(quadratic)]",
                      "    level_search = uniform", *faults, "  }", "}"]
        return canonical("\n".join(f"# {h}" if h else "#" for h in _wrapped(header)) + "\n" + "\n".join(lines) + "\n")

    # ------------------------------------------------------------------ headers
    def _facts(self) -> list[str]:
        """Every modelling choice, one logical line each (wrapped when written)."""
        model, case = self.model, self.model.case
        pf, big = case.power_flow, largest_terms(model)
        ref = model.reference
        out = [
            "Data:",
            f"  network and operating point: {case.origin}. Ybus from pandapower's model of the lines and "
            "transformers (makeYbus of its internal case); bus voltages and machine outputs from its power flow "
            f"(pandapower.runpp, {pf['algorithm']}, converged in {pf['iterations']} iterations, tolerance "
            f"{pf['tolerance_mva']:g} MVA; Ybus reproduces the bus injections to {pf['mismatch_pu']:.2g} pu). "
            f"Base {case.base_mva:g} MVA, f = {model.f_hz:g} Hz.",
            "  machines: the case has no dynamic data (pandapower's format carries none); H and x'_d from "
            f"{model.table.source}. Each subsystem's comment gives its machine's H, x'_d, |E| and power-flow P_g.",
            f"  inertia M_i = 2 H_i / (2 pi f) (the parameters M<bus>); damping D_i = damping * M_i, damping = "
            f"{text_of(self.damping)} 1/s: a uniform choice (the case has no damping data; --damping-rate).",
            "Model (classical machines, constant-admittance loads):",
            "  loads: each bus's demand that is not a machine (P + jQ from the power flow) as the admittance "
            "(P - jQ) / |V|^2 on its bus.",
            "  machine i: constant EMF E_i = V_i + j x'_d,i I_i (power-flow terminal voltage and current) behind "
            "x'_d,i on a new internal node; constant mechanical power; no governors, exciters or saturation.",
            f"  Kron reduction (numpy) of the network to the {len(model.machines)} internal nodes, Y_red = G + jB; "
            "it gives back every machine's power-flow current. Largest off-diagonal |B_ij| = "
            f"{big['max_b']:.5g} pu, |G_ij| = {big['max_g']:.5g} pu.",
            f"  reference frame: the machine at bus {ref.bus} (H = {ref.h} s) is an infinite bus: its angle is "
            "held at its operating value, its EMF fixed. Each other machine's terms split into its reduced-network "
            f"connection to bus {ref.bus} (it depends on the machine's own angle only: the subsystem's own restoring "
            "term) and one coupling per other machine, written both ways.",
            "  states: delta = rotor angle minus its operating angle (rad), omega = speed deviation (rad/s);",
            "    delta_i' = omega_i,",
            "    M_i omega_i' = -D_i omega_i - K_i0 (sin(delta_i + a_i0) - sin a_i0)"
            " + sum_j K_ij (sin(delta_j - delta_i + a_ji) - sin a_ji)",
            f"    with K_ij = |E_i| |E_j| B_ij, a_ji = delta*_j - delta*_i (operating angles of the EMFs), 0 the "
            f"machine at bus {ref.bus}; written expanded, K (sin(x + a) - sin a) = K cos a sin(x) + K sin a "
            "(cos(x) - 1), so that the linearisation at the origin is rational.",
        ]
        if self.keep:
            out.append(
                "  conductances: kept (--conductances keep): each pair also has -K^G_ij (cos(delta_i - delta_j) - "
                "cos a_ij) with K^G_ij = |E_i| |E_j| G_ij, written K^G cos a (cos(x) - 1) - K^G sin a sin(x); the "
                "constant |E_i|^2 G_ii cancels against P_m,i, the electrical power at the operating point (= the "
                f"power flow's P_g to {self._pm_gap():.2g} pu). These terms derive from no shared potential: energy "
                "methods cannot use them.")
        else:
            out.append(
                "  conductances: dropped (--conductances drop, the lossless reduced model that direct methods "
                f"need): every G_ij and G_ii of Y_red is left out; the largest dropped |G_ij| is {big['max_g']:.4g} "
                f"pu, {big['max_g'] / big['max_b']:.3g} times the largest |B_ij| (the largest |G_ij| / |B_ij| of "
                f"one pair is {big['max_g_over_b']:.3g}). P_m,i is the lossless model's electrical power at the "
                "operating point, so that the power flow's angles stay an equilibrium; it differs from the power "
                f"flow's P_g by up to {self._pm_gap():.4g} pu.")
        out += [
            f"  domain: delta in [-{DELTA_MAX}, {DELTA_MAX}] rad; omega in [-{self.omega_max}, {self.omega_max}] "
            "rad/s, the smallest integer at least max_i sqrt(2 sum_j |K_ij| (1 - cos 1.5) / M_i) (the speed "
            "whose kinetic energy is a machine's line energy at the edge of the delta box).",
            f"  numbers: {SIGNIFICANT} significant digits; a pair's coefficients are rounded once and written both "
            "ways, so the two couplings stay the two sides of one potential exactly. Pairs whose |Y_red,ij| is "
            f"below {NEGLIGIBLE:g} of the largest entry are no connection and left out.",
        ]
        return out

    def _pm_gap(self) -> float:
        mods = self.model.machines[:-1]
        return float(np.max(np.abs(self.model.p_m[:-1] - np.array([m.p for m in mods]))))

    def _main_header(self, fault_files: list[str]) -> list[str]:
        model = self.model
        system = f" ({model.table.system})" if model.table.system else ""
        head = [f"{self.name}: the classical machine model of {model.case.label}{system}, {len(self.mods)} machines "
                f"swinging against an infinite bus (bus {model.reference.bus}).",
                f"Generated by `{self.command}`; do not edit by hand.", ""]
        head += self._facts()
        if fault_files:
            head += ["Faults: self-clearing bolted three-phase faults at buses "
                     f"{', '.join(str(b) for b in model.faults)}. A fault that clears itself leaves the network as it "
                     "was, so this model is also the post-fault system; each fault-on model lies beside this file "
                     "(verify { faults = ... }): " + ", ".join(fault_files) + ".",
                     "`cvnlc verify` bounds each fault's critical clearing time from below with the network form's "
                     "certificate."]
        return head

    def _fault_header(self, bus: int) -> list[str]:
        model = self.model
        return [f"{self.name}_fault_bus{bus}: the FAULT-ON system of {self.name}.net while a bolted three-phase fault at "
                f"bus {bus} lasts (bus {bus}'s voltage is 0: the bus is grounded before the Kron reduction). Same "
                "machines, states, reference frame and deviation coordinates (around the PRE-fault operating point) "
                f"as {self.name}.net; the origin is no equilibrium here: the constant term of each der omega is the "
                "accelerating power (P_m,i - P_e,i^fault(0)) / M_i, with P_m,i that of the pre-fault model. The "
                "couplings are those of the fault-on reduced network.",
                f"Generated by `{self.command}` (beside {self.name}.net); do not edit by hand.", ""] + self._facts()
