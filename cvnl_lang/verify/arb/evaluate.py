"""Ball-arithmetic (python-flint ``arb``) enclosures of sympy expressions over one box: the scalar
evaluator (the re-check's fallback for leaves the batched test in ``compiled`` cannot close, and
the point evaluations that confirm counterexamples).

Independent of the torch path: it walks the sympy expression itself and uses no code of
``cvnl_lang.verify.builtin``. For each node it computes a ball enclosure X (plain ball/interval
arithmetic) and a first-order affine form c + g.u +- r (u_k = x_k - m_k, |u_k| <= h_k, c and g
exact arb points, r an exact upper bound), with the same rules as the torch path -- mean-value
forms for functions, products' quadratic terms bounded by the deviations |X_i - c_i| -- and
reports X intersected with the form's range. Rounding is handled by arb itself.
"""
from __future__ import annotations

from fractions import Fraction

import flint
import sympy as sp
from sympy.core.function import AppliedUndef

from cvnl_lang import functions
from cvnl_lang.compiler.directional import split_directional

from .elementary import NAN, RULES, imono, imul, ipow
from .network import bound_network, partial_position

arb = flint.arb
PREC = 106


def _q(x: Fraction) -> arb:
    return arb(flint.fmpq(x.numerator, x.denominator))


def _finite(b: arb) -> bool:
    return b.is_finite()


def _from_interval(lo: arb, hi: arb) -> arb:
    return arb.union(lo, hi)


class Form:
    __slots__ = ("c", "g", "r")

    def __init__(self, c, g, r):
        self.c, self.g, self.r = c, g, r


class BoxEvaluator:
    """Evaluate sympy expressions over the box given by float bounds ``lo``/``hi`` per variable."""

    def __init__(self, variables, lo, hi, functions, prec: int = PREC):
        flint.ctx.prec = prec
        self.vars = {v: k for k, v in enumerate(variables)}
        self.n = len(variables)
        self.lo = [arb(x) for x in lo]
        self.hi = [arb(x) for x in hi]
        self.m = [(a + b) / 2 for a, b in zip(self.lo, self.hi)]           # exact at PREC
        self.h = [((b - a) / 2).abs_upper() for a, b in zip(self.lo, self.hi)]
        self.functions = functions
        self.memo: dict = {}
        self.mlp_memo: dict = {}

    # ---- affine-form helpers -------------------------------------------------------------
    def normalise(self, c: arb, g: list, r) -> Form:
        """Move every ball radius into r so that c and g are exact points."""
        if not (_finite(c) and all(_finite(x) for x in g) and _finite(arb(r))):
            return Form(arb(0), [arb(0)] * self.n, NAN)
        extra = arb(c.rad()) + sum((arb(gk.rad()) * hk for gk, hk in zip(g, self.h)), arb(0))
        return Form(arb(c.mid()), [arb(gk.mid()) for gk in g], (arb(r) + extra).abs_upper())

    def frange(self, f: Form) -> arb:
        if not _finite(arb(f.r)):
            return NAN
        s = sum((gk.abs_upper() * hk for gk, hk in zip(f.g, self.h)), arb(0)) + f.r
        s = s.abs_upper()
        return _from_interval(f.c - s, f.c + s)

    def meet(self, X: arb, f: Form) -> arb:
        J = self.frange(f)
        if not _finite(X):
            return J
        if not _finite(J):
            return X
        try:
            return X.intersection(J)
        except ValueError:   # disjoint: impossible mathematically; keep the interval enclosure
            return X

    @staticmethod
    def dev(f: Form, X: arb):
        if not _finite(X):
            return NAN
        return (X - f.c).abs_upper()

    def f_add(self, a: Form, b: Form) -> Form:
        return self.normalise(a.c + b.c, [x + y for x, y in zip(a.g, b.g)], arb(a.r) + b.r)

    def f_mul(self, a: Form, Xa, b: Form, Xb) -> Form:
        r = a.c.abs_upper() * b.r + b.c.abs_upper() * a.r + self.dev(a, Xa) * self.dev(b, Xb)
        return self.normalise(a.c * b.c, [a.c * y + b.c * x for x, y in zip(a.g, b.g)], r)

    def f_scale(self, a: Form, w: arb) -> Form:
        return self.normalise(a.c * w, [x * w for x in a.g], arb(a.r) * w.abs_upper())

    def f_unary(self, a: Form, Xa, phi, dphi) -> Form:
        """Mean-value form around the exact centre c: phi(c) + phi'(hull(Xa, c)) (a - c)."""
        if not _finite(Xa):
            return Form(arb(0), [arb(0)] * self.n, NAN)
        H = arb.union(Xa, a.c)
        pc, D = phi(a.c), dphi(H)
        if not (_finite(pc) and _finite(D)):
            return Form(arb(0), [arb(0)] * self.n, NAN)
        dm, dr = arb(D.mid()), arb(D.rad())
        r = dm.abs_upper() * a.r + dr * self.dev(a, Xa)
        return self.normalise(pc, [dm * x for x in a.g], r)

    # ---- expressions ---------------------------------------------------------------------
    def eval(self, e: sp.Expr) -> tuple[arb, Form]:
        if e in self.memo:
            return self.memo[e]
        X, f = self._eval(e)
        X = self.meet(X, f)
        self.memo[e] = (X, f)
        return X, f

    def const(self, b: arb):
        return b, self.normalise(b, [arb(0)] * self.n, arb(0))

    def _eval(self, e):  # noqa: C901
        if isinstance(e, sp.Symbol):
            k = self.vars[e]
            g = [arb(0)] * self.n
            g[k] = arb(1)
            return _from_interval(self.lo[k], self.hi[k]), Form(self.m[k], g, arb(0))
        if isinstance(e, (sp.Integer, sp.Rational, sp.Float)):
            r = sp.Rational(e) if isinstance(e, sp.Float) else e
            return self.const(_q(Fraction(int(r.p), int(r.q))))
        if e is sp.pi:
            return self.const(arb.pi())
        if e is sp.E:
            return self.const(arb(1).exp())
        if isinstance(e, (sp.Add, sp.Mul)):
            if isinstance(e, sp.Add):
                groups, rest = split_directional(e)
                items = [self._directional(app, coefs) for app, coefs in groups] + [self.eval(a) for a in rest]
            else:
                items = [self.eval(a) for a in e.args]
            X, f = items[0]
            for Y, g in items[1:]:
                if isinstance(e, sp.Add):
                    X, f = X + Y, self.f_add(f, g)
                else:
                    X, f = imul(X, Y), self.f_mul(f, X, g, Y)
                X = self.meet(X, f)
            return X, f
        if isinstance(e, sp.Pow):
            return self._pow(e)
        if isinstance(e, sp.Abs):
            X, f = self.eval(e.args[0])
            if X >= 0:
                return X, f
            if X <= 0:
                return -X, Form(-f.c, [-x for x in f.g], f.r)
            # Mixed signs. For u >= l (l < 0): |u| = u + e with e in [0, 2|l|]; for u <= h: |u| = -u + e
            # with e in [0, 2h]. arb's ball radii carry ~30 bits, so an enclosure [0, h] comes back as
            # [-h 2^-30, h]: the side form keeps the linear part where the constant form would drop it.
            Y = X.abs_upper()
            l, h = (-X.lower()).abs_upper(), X.upper().abs_upper()
            const = self.normalise(Y / 2, [arb(0)] * self.n, (Y / 2).abs_upper())
            side = (self.normalise(f.c + l, list(f.g), arb(f.r) + l) if l <= h else
                    self.normalise(-f.c + h, [-x for x in f.g], arb(f.r) + h))
            best = side if self.frange(side).rad() < self.frange(const).rad() else const
            return _from_interval(arb(0), Y), best
        name = functions.needs_name(type(e))
        if name is not None:
            rule = RULES[name]
            return self._fn(e, rule.phi, rule.dphi, mono=rule.mono)
        if isinstance(e, AppliedUndef):
            st = self._mlp(e)
            return st["V"]
        if isinstance(e, sp.Derivative):
            fn, k = partial_position(e)
            return self._mlp(fn)["grad"][k]
        raise ValueError(f"unsupported expression {type(e).__name__}: {e}")

    def _fn(self, e, phi, dphi, mono=False):
        Xa, fa = self.eval(e.args[0])
        if mono and isinstance(e.args[0], sp.Symbol):
            # a state's range is the leaf's exact [lo, hi]; its ball is wider by arb's ~30-bit radius,
            # which at a domain's edge (sqrt or log of [0, h]) would leave the domain
            k = self.vars[e.args[0]]
            X = phi(self.lo[k]).union(phi(self.hi[k]))
        else:
            X = (imono(Xa, phi) if mono else phi(Xa)) if _finite(Xa) else NAN
        return X, self.f_unary(fa, Xa, phi, dphi)

    def _pow(self, e):
        base, ex = e.base, e.exp
        Xb, fb = self.eval(base)
        if isinstance(ex, sp.Integer):
            n = int(ex)
            if n == 0:
                return self.const(arb(1))
            if n == 1:
                return Xb, fb
            if n < 0:
                k = -n
                phi = lambda x: 1 / x ** k if not x.contains(0) else NAN  # noqa: E731
                dphi = lambda x: -k / x ** (k + 1) if not x.contains(0) else NAN  # noqa: E731
            else:
                phi = lambda x: x ** n  # noqa: E731
                dphi = lambda x: n * ipow(x, n - 1)  # noqa: E731
                return ipow(Xb, n), self.f_unary(fb, Xb, phi, dphi)
        elif isinstance(ex, sp.Rational):
            q = _q(Fraction(int(ex.p), int(ex.q)))
            phi = lambda x: (q * x.log()).exp() if x > 0 else NAN  # noqa: E731
            dphi = lambda x: q * ((q - 1) * x.log()).exp() if x > 0 else NAN  # noqa: E731
            return self._monotone_power(base, Xb, ex > 0, phi), self.f_unary(fb, Xb, phi, dphi)
        else:
            raise ValueError(f"unsupported power with symbolic exponent: {e}")
        X = phi(Xb) if _finite(Xb) else NAN
        return X, self.f_unary(fb, Xb, phi, dphi)

    def _monotone_power(self, base, Xb, positive: bool, phi) -> arb:
        """x^r for a non-integer rational r, monotone on x >= 0, from the ends of the base's range
        (a state's exact leaf ends; 0^r = 0 for r > 0, so sqrt of [0, h] keeps its lower end)."""
        if isinstance(base, sp.Symbol):
            k = self.vars[base]
            ends = (self.lo[k], self.hi[k])
        elif _finite(Xb):
            ends = (Xb.lower(), Xb.upper())
        else:
            return NAN
        if not ends[0] >= 0:
            return NAN
        values = [arb(0) if (positive and end == 0) else phi(end) for end in ends]
        return values[0].union(values[1])

    def _directional(self, app: AppliedUndef, coefs: list) -> tuple[arb, Form]:
        """sum_k t_k dF/dx_k: the ball is the intersection of the forward push (mlp.mlp_dir_forms)
        and the sum of the partials times t; the form is the one with the smaller range."""
        from .mlp import mlp_dir_forms
        st = self._mlp(app)
        ts = [self.eval(t) for t in coefs]
        Xf, ff = mlp_dir_forms(self, bound_network(app, self.functions), st, ts)
        Xs, fs = None, None
        for (Xg, fg), (Xt, ft) in zip(st["grad"], ts):
            f = self.f_mul(fg, Xg, ft, Xt)
            X = self.meet(imul(Xg, Xt), f)
            if Xs is None:
                Xs, fs = X, f
            else:
                fs = self.f_add(fs, f)
                Xs = self.meet(Xs + X, fs)
        best = ff if self.frange(ff).rad() < self.frange(fs).rad() else fs
        if not _finite(Xf):
            return Xs, best
        if not _finite(Xs):
            return Xf, best
        try:
            return Xf.intersection(Xs), best
        except ValueError:   # disjoint: impossible mathematically; keep one enclosure then
            return Xs, best

    def _mlp(self, app: AppliedUndef) -> dict:
        key = app
        if key in self.mlp_memo:
            return self.mlp_memo[key]
        from .mlp import mlp_forms
        nf = bound_network(app, self.functions)
        ins = [self.eval(a) for a in app.args]
        st = mlp_forms(self, nf, ins)
        self.mlp_memo[key] = st
        return st
