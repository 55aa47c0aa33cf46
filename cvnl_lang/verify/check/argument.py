"""The argument of a certificate, re-derived step by step from certificate.json alone.

Claim: every trajectory of the network that starts in R = prod_i {x_i in D_i : V_i(x_i) <= c_i}
(the certificate's region) converges to the origin. It follows, by the paper's propositions,
from these facts, each checked here against an answer whose obligation states exactly what the
step needs (rebuilt here from the model and the candidates) and whose leaves re-check:

Step 1 (Proposition 1, quadratic V_i = x_i' P_i x_i, levels c_i, p_i):
  the ellipsoids {V_i <= c_i} lie inside the domains; the bounds lam_min(Q_i) >= q_i,
  lam_min(P_i) >= a_i > 0, lam_max(P_i) <= b_i hold exactly (Q_i = -(A_i'P_i + P_i A_i),
  A_i = Df_i(0)); r_ii^2 >= sup ||P_i Dg_i||_F^2 and r_ij^2 >= sup ||P_i DG_ij||_F^2 on the
  ellipsoids (answers local.*, local_gain.*); Lambda is exactly (gain1)/(gain2) of these numbers;
  0 < p <= c and Lambda p < 0.  Then prod {V_i <= p_i} is invariant and attracted to 0.
Steps 2 and 3 (Proposition 2, one reach chain per step, levels v^0, v^1, ..., v^M):
  the start set {x in D_i : V_i <= v^0_i} is closed inside D_i (quadratic: ellipsoid in the
  domain; learned: v^0_i below V_i's minimum on every face of D_i, answers boxcap.*); for each
  iteration m the source boxes B_j contain {V_j <= v^m_j} (quadratic: exactly; learned: answers
  srcbox.*); on the band v^{m+1}_i < V_i <= v^m_i, grad V_i . (f_i + sum_j G_ij) <= -eps for every
  x_j in B_j (answers reach_band.* / reach_direct.*, the coupling terms relaxed to the boxes as
  below); v^{m+1} <= v^m; v^M <= the target, which is Step 1's p for quadratic chains, and for
  learned ones levels t_i with {V_i <= t_i} inside Step 2's start set (answers
  level.<kind>_in_step2.*).  Then R = {V <= v^0} reaches the target set in finite time.
Relaxation of a coupling term h(x_i, x_j) affine in x_j over a box with centre m and radius r:
  sup_{x_j} h = h(x_i, 0) + sum_k (dh/dx_jk m_k + |dh/dx_jk| r_k). A term that is not affine but
  equals a_0(x_i) + sum_k a_k(x_i) phi_k(x_j) (after expanding products and trigonometric sums;
  separated here, by this module's own code) is bounded by a_0 + sum_k (a_k (l_k + h_k)/2 +
  |a_k| (h_k - l_k)/2), [l_k, h_k] an arb enclosure of phi_k over the box (arb/ranges.py, trusted
  as the leaves' arb is). Otherwise x_j stays a variable.
"""
from __future__ import annotations

from fractions import Fraction

import sympy as sp

from cvnl_lang.verify.arb.ranges import feature_range

from .answers import Answers
from .errors import CheckFailure
from .linalg import lam_max_at_most, lam_min_at_least, lam_min_at_least_pencil, linearisation, to_fraction
from .model import Model, exact
from .statements import Projection, covers, same_expr


def _levels(d, step: str, what: str) -> dict[str, Fraction]:
    if not isinstance(d, dict):
        raise CheckFailure(step, f"{what} are missing")
    return {str(k): exact(v, f"{what} of {k}") for k, v in d.items()}


def _need(cond: bool, step: str, message: str) -> None:
    if not cond:
        raise CheckFailure(step, message)


class Argument:
    def __init__(self, cert: dict, model: Model, answers: Answers):
        self.cert, self.m, self.answers = cert, model, answers
        self.conclusions: list[str] = []
        self._inv: dict[str, sp.Matrix] = {}
        self._linear: dict[str, tuple] = {}

    # ------------------------------------------------------------ quadratic geometry
    def quad(self, n):
        try:
            return self.m.candidates["quadratic"][n]
        except KeyError:
            raise CheckFailure("candidates", f"no quadratic candidate of {n}") from None

    def linear_part(self, n: str) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
        """(A, Q, Dg) of subsystem n: A = Df(0), Q = -(A'P + PA) for its quadratic P, Dg = D(f - Ax)."""
        if n not in self._linear:
            sub, q = self.m.subsystems[n], self.quad(n)
            A = linearisation(sub.f, sub.symbols)
            x = sp.Matrix(sub.symbols)
            self._linear[n] = (A, -(A.T * q.P + q.P * A), (sub.f - A * x).jacobian(x))
        return self._linear[n]

    def ellipsoid(self, n: str, level: Fraction) -> dict:
        """Projections of {x_n' P_n x_n <= level}: |x_k| <= sqrt(level (P^-1)_kk)."""
        if n not in self._inv:
            self._inv[n] = self.quad(n).P.inv()
        syms = self.m.subsystems[n].symbols
        return {s: Projection(radius_sq=level * to_fraction(self._inv[n][k, k])) for k, s in enumerate(syms)}

    def ellipsoid_inside(self, n: str, level: Fraction, step: str) -> None:
        sub = self.m.subsystems[n]
        for s, proj in self.ellipsoid(n, level).items():
            lo, hi = sub.box[s]
            half = min(-lo, hi)
            _need(half > 0 and proj.radius_sq < half * half, step,
                  f"the ellipsoid {{V_{n} <= {level}}} is not inside the domain of {s}")

    # ------------------------------------------------------------ Step 1
    def local(self, step: dict) -> dict[str, Fraction]:
        name = "local"
        m, names = self.m, self.m.names
        c = _levels(step.get("c"), name, "levels c")
        p = _levels(step.get("p"), name, "levels p")
        r_self = _levels(step.get("r_self"), name, "r_self")
        r_pair = _levels(step.get("r_pair"), name, "r_pair")
        _need(set(c) == set(p) == set(names), name, "c and p must name every subsystem")
        origin = {x: 0 for sub in m.subsystems.values() for x in sub.symbols}
        for n in names:
            _need(all(sp.simplify(e.subs(origin)) == 0 for e in m.subsystems[n].f), name,
                  f"the origin is not an equilibrium of {n}")
        for (t, s), G in m.couplings.items():
            _need(all(sp.simplify(e.subs(origin)) == 0 for e in G), name,
                  f"the coupling {t} <- {s} does not vanish at the origin")
        if step.get("gain_form", "paper") == "weighted":
            return self.local_weighted(step, c, p, r_self, r_pair)
        _need(step.get("gain_form", "paper") == "paper", name, f"unknown gain form {step.get('gain_form')!r}")
        bounds = {}
        for n in names:
            q = self.quad(n)
            self.ellipsoid_inside(n, c[n], name)
            _need(0 < p[n] <= c[n], name, f"p of {n} is not in (0, c]")
            b = (step.get("bounds") or {}).get(n) or {}
            lq, lp, up = (exact(b.get(k), f"{k} of {n}") for k in ("lam_min_Q", "lam_min_P", "lam_max_P"))
            _A, Q, Dg = self.linear_part(n)
            _need(lam_min_at_least(Q, lq), name, f"lam_min(Q) of {n} is below {lq}")
            _need(lp > 0 and lam_min_at_least(q.P, lp), name, f"lam_min(P) of {n} is below {lp}")
            _need(lam_max_at_most(q.P, up), name, f"lam_max(P) of {n} is above {up}")
            bounds[n] = (lq, lp, up)
            frob2 = sp.Add(*[e ** 2 for e in q.P * Dg])
            self._self_sup(f"local.{n}", n, c[n], frob2, r_self.get(n), "r_self")
        for (t, s), G in m.couplings.items():
            st, ss = m.subsystems[t], m.subsystems[s]
            DG = G.jacobian(sp.Matrix(st.symbols + ss.symbols))
            frob2 = sp.expand(sp.Add(*[e ** 2 for e in self.quad(t).P * DG]))
            total = self._pair_sup(t, s, c, frob2)
            key = f"{t}.{s}"
            _need(key in r_pair and r_pair[key] >= 0 and r_pair[key] ** 2 >= total, name,
                  f"r_pair of {key} is below the certified sup")
        idx = {n: k for k, n in enumerate(names)}
        lam = [[Fraction(0)] * len(names) for _ in names]
        for i in names:
            lq, lp, up = bounds[i]
            coupling = sum((r for k, r in r_pair.items() if k.split(".")[0] == i), Fraction(0))
            lam[idx[i]][idx[i]] = -lq / up + 2 * (r_self[i] + coupling) / lp
        for (t, s) in m.couplings:
            lam[idx[t]][idx[s]] += r_pair[f"{t}.{s}"] / bounds[s][1]
        _need(set(r_pair) == {f"{t}.{s}" for t, s in m.couplings}, name, "r_pair must name every coupling")
        self._same_lambda(step, lam)
        for i, n in enumerate(names):
            _need(sum(lam[i][k] * p[names[k]] for k in range(len(names))) < 0, name, f"(Lambda p)_{n} is not < 0")
        self.conclusions.append("Step 1: prod {V_i <= p_i} is invariant and attracted to the origin")
        return p

    def local_weighted(self, step: dict, c, p, rho, b) -> dict[str, Fraction]:
        """Step 1 in the P-weighted norms (w_i = sqrt(V_i)):
        dw_i/dt <= (-mu_i/2 + rho_i + sum_j a_ij) w_i + sum_j b_ij w_j, with Q~_i - mu_i P_i >= 0 where
        Q~_i = -(A~_i'P_i + P_i A~_i), A~_i = A_i + sum_j C_ij, C_ij = D_{x_i}G_ij(0), and rho_i, a_ij,
        b_ij bounding sup ||P_i^(1/2) M P_k^(-1/2)||_F = sqrt(sup tr(M' P_i M P_k^-1)) of M = Dg_i,
        D_{x_i}G_ij - C_ij (k = i) and D_{x_j}G_ij (k = j) on the ellipsoids."""
        name, m, names = "local", self.m, self.m.names
        p_w = _levels(step.get("p_w"), name, "p_w")
        mu = _levels(step.get("decay"), name, "decay rates")
        a = _levels(step.get("r_own"), name, "r_own")
        _need(set(p_w) == set(names) and set(mu) == set(names), name, "p_w and the decay rates must name every subsystem")
        keys = {f"{t}.{s}" for t, s in m.couplings}
        _need(set(a) == keys and set(b) == keys, name, "r_own and r_pair must name every coupling")

        def wfrob(M, P_out, P_in):
            return sp.expand((M.T * P_out * M * P_in.inv()).trace())

        for n in names:
            q = self.quad(n)
            self.ellipsoid_inside(n, c[n], name)
            bq = exact(((step.get("bounds") or {}).get(n) or {}).get("lam_min_Q"), f"lam_min_Q of {n}")
            A, Q_isolated, Dg = self.linear_part(n)
            _need(lam_min_at_least(Q_isolated, bq), name, f"lam_min(Q) of {n} is below {bq}")
            _need(p_w[n] > 0 and p_w[n] ** 2 == p[n] and p[n] <= c[n], name, f"p of {n} is not p_w^2 in (0, c]")
            A_coupled = A   # with the couplings' own-state linear parts, with their sign
            for (t, s), G in m.couplings.items():
                if t == n:
                    A_coupled = A_coupled + self._own_linear(t, s, G)
            Q = -(A_coupled.T * q.P + q.P * A_coupled)
            _need(lam_min_at_least_pencil(Q, q.P, mu[n]), name, f"Q~ - mu P of {n} is not >= 0")
            self._self_sup(f"local_w.{n}", n, c[n], wfrob(Dg, q.P, q.P), rho.get(n), "rho")
        for (t, s), G in m.couplings.items():
            st, ss = m.subsystems[t], m.subsystems[s]
            DG = G.jacobian(sp.Matrix(st.symbols + ss.symbols))
            nt = len(st.symbols)
            P_t, P_s = self.quad(t).P, self.quad(s).P
            for which, stated, expr in (("own", a, wfrob(DG[:, :nt] - self._own_linear(t, s, G), P_t, P_t)),
                                        ("other", b, wfrob(DG[:, nt:], P_t, P_s))):
                total = self._pair_sup(t, s, c, expr, f"local_w_gain.{t}.{s}.{which}")
                key = f"{t}.{s}"
                _need(stated[key] >= 0 and stated[key] ** 2 >= total, name, f"gain {which} of {key} is below its sup")
        idx = {n: k for k, n in enumerate(names)}
        lam = [[Fraction(0)] * len(names) for _ in names]
        for i in names:
            lam[idx[i]][idx[i]] = -mu[i] / 2 + rho[i] + sum((r for k, r in a.items() if k.split(".")[0] == i), Fraction(0))
        for (t, s) in m.couplings:
            lam[idx[t]][idx[s]] += b[f"{t}.{s}"]
        self._same_lambda(step, lam)
        for i, n in enumerate(names):
            _need(sum(lam[i][k] * p_w[names[k]] for k in range(len(names))) < 0, name, f"(Lambda' p_w)_{n} is not < 0")
        self.conclusions.append("Step 1 (weighted gains): prod {V_i <= p_i} is invariant and attracted to the origin")
        return p

    def _self_sup(self, id_: str, n: str, level: Fraction, goal: sp.Expr, stated, what: str) -> None:
        """``stated``^2 bounds the certified sup of ``goal`` over {V_n <= level} (answer ``id_``)."""
        sub, q = self.m.subsystems[n], self.quad(n)
        e, _ob = self.answers.find("local", id_, dict(
            variables=sub.symbols, domain=sub.box, projections=self.ellipsoid(n, level),
            region=[(q.V, None, level)], goal=goal, candidates=[q]))
        sup = self.answers.sup(e, "local")
        _need(stated is not None and stated >= 0 and (sup is None or stated ** 2 >= sup), "local",
              f"{what} of {n} is below the certified sup")

    def _own_linear(self, t: str, s: str, G: sp.Matrix) -> sp.Matrix:
        """C_ts = D_{x_t}G_ts at the origin (exact)."""
        st, ss = self.m.subsystems[t], self.m.subsystems[s]
        C = G.jacobian(sp.Matrix(st.symbols)).subs({x: 0 for x in st.symbols + ss.symbols})
        _need(all(isinstance(v, sp.Rational) for v in C), "local", f"D_x G of {t} <- {s} at 0 is not rational")
        return C

    def _same_lambda(self, step: dict, lam) -> None:
        names, name = self.m.names, "local"
        stated = step.get("Lambda")
        _need(isinstance(stated, list) and len(stated) == len(names)
              and all(isinstance(r, list) and len(r) == len(names) for r in stated), name, "Lambda is malformed")
        for i in range(len(names)):
            for j in range(len(names)):
                _need(exact(stated[i][j], "Lambda") == lam[i][j], name,
                      f"Lambda[{names[i]}][{names[j]}] is not what the certified gains give")

    def _pair_sup(self, t, s, c, frob2, base_id: str | None = None) -> Fraction:
        """Upper bound of sup ||P_t DG_ts||_F^2 over both ellipsoids: one answer, or a target part
        and a source part (each a function of one subsystem) whose goals sum to it."""
        m, name = self.m, "local"
        st, ss = m.subsystems[t], m.subsystems[s]
        if frob2 == 0:
            return Fraction(0)
        both = dict(variables=st.symbols + ss.symbols, domain={**st.box, **ss.box},
                    projections={**self.ellipsoid(t, c[t]), **self.ellipsoid(s, c[s])},
                    region=[(self.quad(t).V, None, c[t]), (self.quad(s).V, None, c[s])], goal=frob2)
        base_id = base_id or f"local_gain.{t}.{s}"
        whole = self.answers.find_optional(base_id, both)
        if whole is not None:
            sup = self.answers.sup(whole[0], name)
            return sup if sup is not None else Fraction(0)
        total, goals = Fraction(0), []
        for side, n in (("target", t), ("source", s)):
            sub = m.subsystems[n]
            found = self.answers.find_optional(f"{base_id}.{side}", dict(
                variables=sub.symbols, domain=sub.box, projections=self.ellipsoid(n, c[n]),
                region=[(self.quad(n).V, None, c[n])], goal=None))
            if found is not None:
                goals.append(found[1].goal)
                sup = self.answers.sup(found[0], name)
                total += sup if sup is not None else 0
        _need(bool(goals) and same_expr(sp.Add(*goals), frob2), name,
              f"the {base_id} answers do not add up to the gain's norm")
        return total

    # ------------------------------------------------------------ Steps 2 and 3
    def start_inside(self, kind: str, n: str, level: Fraction, step: str) -> None:
        if kind == "quadratic":
            self.ellipsoid_inside(n, level, step)
            return
        sub, cand = self.m.subsystems[n], self.m.candidates[kind][n]
        for s in sub.symbols:
            for side, val in (("lo", sub.box[s][0]), ("hi", sub.box[s][1])):
                face = {**sub.box, s: (val, val)}
                e, _ob = self.answers.find(step, f"boxcap.{kind}.{n}.{s.name.split('.', 1)[1]}_{side}", dict(
                    variables=sub.symbols, domain=face, projections=None, region=[], goal=-cand.V,
                    candidates=[cand]))
                sup = self.answers.sup(e, step)
                _need(sup is not None and level < -sup, step,
                      f"{{V_{n} <= {level}}} may touch the {side} face of {s}")

    def boxes_valid(self, kind: str, n: str, level: Fraction, box: dict, step: str, read: set) -> None:
        sub = self.m.subsystems[n]
        for s in sub.symbols:
            _need(s in box, step, f"the source box of {n} has no {s}")
            if kind == "quadratic":
                proj = self.ellipsoid(n, level)[s]
            elif s not in read:
                proj = None
            else:
                cand = self.m.candidates[kind][n]
                ends = []
                for sign, tag in ((1, "+"), (-1, "-")):
                    e, _ob = self.answers.find(step, f"srcbox.{kind}.{n}.{s.name.split('.', 1)[1]}{tag}", dict(
                        variables=sub.symbols, domain=sub.box, projections=None, region=[(cand.V, None, level)],
                        goal=sign * s, candidates=[cand]))
                    ends.append(self.answers.sup(e, step, empty=Fraction(-1)))
                proj = Projection(lo=-ends[1], hi=ends[0])
            _need(covers(box[s], sub.box[s], proj), step, f"the source box of {s} misses part of {{V_{n} <= {level}}}")

    def chain(self, step: dict, kind: str, target: dict[str, Fraction]) -> dict[str, Fraction]:
        name, m = step.get("name", f"reach({kind})"), self.m
        iters = [_levels(lv, name, "iteration levels") for lv in step.get("iterations") or []]
        _need(bool(iters), name, "no iterations")
        start = _levels(step.get("levels"), name, "start levels")
        _need(iters[0] == start, name, "the first iteration is not the step's levels")
        for lv in iters:
            _need(set(lv) == set(m.names), name, "an iteration does not name every subsystem")
        boxes_seq = step.get("source_boxes")
        _need(isinstance(boxes_seq, list) and len(boxes_seq) == len(iters) - 1, name,
              "one set of source boxes per iteration is needed")
        for n in m.names:
            self.start_inside(kind, n, start[n], name)
        read = set()
        for (t, s), G in m.couplings.items():
            read |= set(m.subsystems[s].symbols) & set().union(*[e.free_symbols for e in G])
        gains_seq = step.get("gains") or []
        for it in range(len(iters) - 1):
            v, nxt = iters[it], iters[it + 1]
            boxes = self._boxes(boxes_seq[it], name)
            for n in m.names:
                self.boxes_valid(kind, n, v[n], boxes[n], name, read)
            for n in m.names:
                _need(nxt[n] <= v[n], name, f"iteration {it + 1} raises the level of {n}")
                self._reach(kind, n, v[n], nxt[n], boxes, name)
            if it < len(gains_seq):
                self._gains(kind, v, boxes, gains_seq[it], name)
        last = iters[-1]
        for n in m.names:
            _need(last[n] <= target[n], name, f"the last iteration does not reach the target set of {n}")
        self.conclusions.append(f"{name}: prod {{V_i <= v^0_i}} reaches the target set in finite time")
        return start

    def _boxes(self, d, step) -> dict:
        try:
            out = {}
            for n, per in d.items():
                syms = {s.name: s for s in self.m.subsystems[n].symbols}
                out[n] = {syms[k]: (exact(lo, "box"), exact(hi, "box")) for k, (lo, hi) in per.items()}
            _need(set(out) == set(self.m.names), step, "source boxes must name every subsystem")
            return out
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise CheckFailure(step, f"malformed source boxes: {e}") from e

    def _decrease(self, kind: str, n: str, boxes: dict):
        m = self.m
        cand, sub = m.candidates[kind][n], m.subsystems[n]
        total = sp.Add(*[g * fk for g, fk in zip(cand.grad, list(sub.f))])
        extra_vars, extra_dom, extra_proj = [], {}, {}
        for (t, s), G in m.couplings.items():
            if t != n:
                continue
            term = sp.Add(*[g * gk for g, gk in zip(cand.grad, list(G))])
            relaxed, left = relax(term, boxes[s])
            for x in left:
                extra_vars.append(x)
                extra_dom[x] = m.subsystems[s].box[x]
                extra_proj[x] = Projection(lo=boxes[s][x][0], hi=boxes[s][x][1])
            total = total + relaxed
        return total, extra_vars, extra_dom, extra_proj

    def _reach(self, kind, n, outer, inner, boxes, step):
        m = self.m
        cand, sub = m.candidates[kind][n], m.subsystems[n]
        total, xv, xdom, xproj = self._decrease(kind, n, boxes)
        own = {s: Projection(lo=boxes[n][s][0], hi=boxes[n][s][1]) for s in sub.symbols}
        common = dict(variables=sub.symbols + xv, domain={**sub.box, **xdom}, projections={**own, **xproj},
                      candidates=[cand])
        band_claim = dict(common, region=[(cand.V, inner, outer)], goal=total, bound=-m.eps)
        band = self.answers.find_optional(f"reach_band.{n}", band_claim, step)
        if band is not None:
            _need(band[0].get("answer") == "PROVED", step, f"reach_band.{n} is not proved")
            return
        if not self.answers.by_id.get(f"reach_direct.{n}"):
            self.answers.find(step, f"reach_band.{n}", band_claim)   # fails, saying why
        e, _ob = self.answers.find(step, f"reach_direct.{n}", dict(
            common, region=[(cand.V, None, outer), (total, -m.eps, None)], goal=cand.V))
        sup = self.answers.sup(e, step)
        _need(sup is None or inner >= sup, step, f"the level {inner} of {n} is below the certified sup {sup}")

    def _gains(self, kind, v, boxes, gains: dict, step):
        m = self.m
        for key, g in (gains or {}).items():
            t, _, s = str(key).partition(".")
            _need((t, s) in m.couplings, step, f"a gain of an unknown coupling {key}")
            cand, sub = m.candidates[kind][t], m.subsystems[t]
            G = m.couplings[(t, s)]
            relaxed, left = relax(sp.Add(*[a * b for a, b in zip(cand.grad, list(G))]), boxes[s])
            _need(not left, step, f"gain {key} is not a function of {t} alone")
            e, _ob = self.answers.find(step, f"gain.{t}.{s}", dict(
                variables=sub.symbols, domain=sub.box,
                projections={x: Projection(lo=boxes[t][x][0], hi=boxes[t][x][1]) for x in sub.symbols},
                region=[(cand.V, None, v[t])], goal=relaxed, candidates=[cand]))
            sup = self.answers.sup(e, step)
            _need(sup is None or exact(g, "gain") >= sup, step, f"gain {key} is below its certified sup")

    def learned_targets(self, kind: str, quad_levels: dict, stated) -> dict[str, Fraction]:
        name = f"reach({kind}) targets"
        target = _levels(stated, name, "targets")
        for n in self.m.names:
            sub, cand, q = self.m.subsystems[n], self.m.candidates[kind][n], self.quad(n)
            e, _ob = self.answers.find(name, f"level.{kind}_in_step2.{n}", dict(
                variables=sub.symbols, domain=sub.box, projections=None, region=[(q.V, quad_levels[n], None)],
                goal=-cand.V, candidates=[cand, q]))
            sup = self.answers.sup(e, name)
            _need(n in target and (sup is None or target[n] < -sup), name,
                  f"{{V_{n} <= {target.get(n)}}} is not shown inside Step 2's set")
        return target

    # ------------------------------------------------------------ Step 0
    def isolated(self, kind: str, n: str, claim: dict, lam_min_Q: Fraction | None, quad_outer) -> None:
        step = f"isolated {kind} {n}"
        if not claim.get("ok"):
            return
        m = self.m
        sub, cand = m.subsystems[n], m.candidates[kind][n]
        inner, outer = exact(claim.get("inner"), "inner level"), exact(claim.get("outer"), "outer level")
        dV = sp.Add(*[g * fk for g, fk in zip(cand.grad, list(sub.f))])
        common = dict(variables=sub.symbols, domain=sub.box, projections=None, goal=-cand.V, candidates=[cand])
        if kind == "quadratic":
            _need(lam_min_Q is not None, step, "no lam_min(Q) bound to check the local level with")
            _A, _Q, Dg = self.linear_part(n)
            thr = (lam_min_Q - m.eps) / 2
            _need(thr > 0, step, "lam_min(Q) <= margin")
            e, _ob = self.answers.find(step, f"level.local.{n}", dict(
                common, region=[(sp.Add(*[x ** 2 for x in cand.P * Dg]), thr * thr, None)]))
            self.ellipsoid_inside(n, outer, step)
            self.ellipsoid_inside(n, inner, step)
        else:
            e, _ob = self.answers.find(step, f"level.{kind}_incl.{n}", dict(
                common, region=[(self.quad(n).V, quad_outer, None)], candidates=[cand, self.quad(n)]))
            self.start_inside(kind, n, outer, step)
        sup = self.answers.sup(e, step)
        _need(sup is None or inner < -sup, step, f"the inner level {inner} is not below the certified inf")
        roa = "quad_roa" if kind == "quadratic" else f"{kind}_roa"
        e, _ob = self.answers.find(step, f"level.{roa}.{n}", dict(
            common, region=[(cand.V, inner, None), (dV, -m.eps, None)]))
        sup = self.answers.sup(e, step)
        _need(sup is None or outer < -sup, step, f"the outer level {outer} is not below the certified inf")
        _need(inner <= outer, step, "inner level above the outer level")


def relax(expr: sp.Expr, box: dict):
    """sup over the box's variables of ``expr`` where it is affine in them or separates into
    target parts times source features (see the module doc); (expr, the variables kept) otherwise."""
    src = [s for s in box if expr.has(s)]
    if not src:
        return expr, []
    if any(sp.diff(expr, a, b) != 0 for a in src for b in src):
        bounded = _over_features(expr, box)
        return (bounded, []) if bounded is not None else (expr, src)
    out = expr.subs({s: 0 for s in src})
    for s in src:
        lo, hi = box[s]
        slope = sp.diff(expr, s)
        out = out + slope * sp.Rational(lo + hi, 2) + sp.Abs(slope) * sp.Rational(hi - lo, 2)
    return out, []


def _over_features(expr: sp.Expr, box: dict) -> sp.Expr | None:
    """a_0 + sum_k (a_k mid_k + |a_k| rad_k) over the ranges of the features phi_k of ``expr``,
    or None when some term mixes target and source states in one factor or a range is unbounded."""
    src = set(box)
    parts: dict = {}
    for term in sp.Add.make_args(sp.expand(sp.expand_trig(expr))):
        mine = [f for f in sp.Mul.make_args(term) if f.free_symbols & src]
        if any(f.free_symbols - src for f in mine):
            return None
        phi = sp.Mul(*mine)
        parts[phi] = parts.get(phi, sp.Integer(0)) + sp.Mul(*[f for f in sp.Mul.make_args(term) if f not in mine])
    out = parts.pop(sp.Integer(1), sp.Integer(0))
    for phi, a in parts.items():
        bounds = feature_range(phi, {s: box[s] for s in phi.free_symbols})
        if bounds is None:
            return None
        lo, hi = bounds
        out = out + a * sp.Rational(lo + hi, 2) + sp.Abs(a) * sp.Rational(hi - lo, 2)
    return out
