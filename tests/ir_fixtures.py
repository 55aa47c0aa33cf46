"""Hand-built SystemIR objects for the paper's network, for tests of passes that must not depend
on the parser (derive, obligations, SMT-LIB, training, verifier). The parser's tests check that
examples/vdp10/*.net lower to the same IR."""
from __future__ import annotations

from cvnl_lang.compiler.ir import (Bin, CouplingIR, LyapunovIR, Num, Pow, StateIR, StrategyIR, SubsystemIR,
                                   SystemIR, Var)

MU = ["1.25", "2.4", "1.96", "1.7", "0.81", "0.81", "0.62", "2.23", "1.7", "1.92"]
D3 = [(1, 9, "-0.04"), (2, 6, "0.02"), (2, 9, "-0.08"), (3, 2, "-0.01"), (3, 10, "-0.10"), (4, 3, "-0.05"),
      (4, 9, "-0.05"), (5, 7, "-0.01"), (5, 10, "0.05"), (6, 1, "-0.01"), (6, 8, "-0.02"), (7, 3, "0.05"),
      (7, 5, "0.07"), (8, 3, "-0.07"), (8, 7, "-0.04"), (9, 2, "-0.06"), (9, 6, "0.04"), (10, 4, "0.08"),
      (10, 8, "0.07")]
D4 = [(1, 2, "-0.01"), (1, 10, "-0.04"), (2, 3, "0.04"), (2, 7, "-0.01"), (3, 4, "-0.08"), (3, 8, "0.04"),
      (3, 9, "-0.01"), (4, 6, "0.05"), (4, 10, "-0.01"), (5, 1, "0.08"), (5, 3, "0.02"), (5, 8, "0.08"),
      (6, 2, "0.02"), (6, 3, "0.01"), (6, 10, "0.09"), (7, 2, "0.05"), (7, 3, "-0.10"), (7, 4, "-0.06"),
      (8, 2, "-0.08"), (8, 4, "-0.03"), (9, 5, "0.03"), (9, 6, "0.03"), (10, 2, "0.04"), (10, 4, "0.05"),
      (10, 5, "0.01")]

NEURAL_2x30 = {"hidden": [30, 30], "activation": "tanh",
               "zubov": {"alpha": "0.1", "psi": "alpha * (1 + W) * norm2(x)"},
               "training": {"collocation": 300000, "data": 3000, "epochs": 20, "lr": "1e-3", "batch": 32,
                            "seed": 0}}


def van_der_pol(name: str, mu: str) -> SubsystemIR:
    x1, x2 = Var(name, "x1"), Var(name, "x2")
    # der x2 = x1 - mu * (1 - x1^2) * x2
    rhs2 = Bin("-", x1, Bin("*", Bin("*", Num(mu), Bin("-", Num("1"), Pow(x1, Num("2")))), x2))
    return SubsystemIR(name, "VanDerPol", {"mu": mu},
                       (StateIR("x1", "-2.5", "2.5"), StateIR("x2", "-5.5", "5.5")),
                       {"x1": Bin("*", Num("-1"), x2), "x2": rhs2})


def vdp10(density: int = 3, neural: dict | None = NEURAL_2x30) -> SystemIR:
    subs = tuple(van_der_pol(f"S{i + 1}", mu) for i, mu in enumerate(MU))
    edges = D3 if density == 3 else D4
    cps = tuple(CouplingIR(f"S{i}", f"S{j}", "x2",
                           Bin("*", Bin("*", Num(m), Var(f"S{i}", "x1")), Var(f"S{j}", "x2")))
                for i, j, m in edges)
    names = tuple(s.name for s in subs)
    lys = [LyapunovIR("quadratic", names, {"Q": "identity"})]
    if neural is not None:
        lys.append(LyapunovIR("neural", names, neural))
    return SystemIR(f"vdp10_d{density}", subs, cps, tuple(lys), StrategyIR())


def toy2() -> SystemIR:
    """Two damped linear-ish oscillators, coupled weakly: readable by hand."""
    a = SubsystemIR("A", None, {}, (StateIR("x", "-2", "2"), StateIR("y", "-2", "2")),
                    {"x": Var("A", "y"),
                     "y": Bin("-", Bin("*", Num("-1"), Var("A", "x")), Var("A", "y"))})
    b = SubsystemIR("B", None, {}, (StateIR("z", "-1", "1"),),
                    {"z": Bin("-", Bin("*", Num("-1"), Var("B", "z")), Pow(Var("B", "z"), Num("3")))})
    cps = (CouplingIR("A", "B", "y", Bin("*", Num("0.1"), Var("B", "z"))),
           CouplingIR("B", "A", "z", Bin("*", Num("0.05"), Bin("*", Var("B", "z"), Var("A", "x")))))
    return SystemIR("toy2", (a, b), cps, (LyapunovIR("quadratic", ("A", "B"), {"Q": "identity"}),), StrategyIR())
