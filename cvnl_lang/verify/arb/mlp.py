"""Affine forms of a tanh MLP's value and gradient in arb (forward pass, then backward pass).

Hidden layers z_k = W_k a_{k-1} + b_k, a_k = tanh(z_k), s_k = sech^2(z_k); V = W_L a + b_L;
grad = W_0^T (s_0 * W_1^T (s_1 * ... W_L^T)). Each quantity has a ball X and a form, exactly as
for scalar expressions in ``evaluate``.
"""
from __future__ import annotations

import flint

from .evaluate import imono, imul, isech2

arb = flint.arb


def _linear(ev, W, b, xs):
    """xs: list of (X, Form); W: rows of arb; b: list of arb or None."""
    out = []
    for i, row in enumerate(W):
        X = b[i] if b is not None else arb(0)
        c = b[i] if b is not None else arb(0)
        g = [arb(0)] * ev.n
        r = arb(0)
        for w, (Xj, fj) in zip(row, xs):
            if w == 0:
                continue
            X = X + w * Xj
            c = c + w * fj.c
            g = [gk + w * fk for gk, fk in zip(g, fj.g)]
            r = r + abs(w) * fj.r
        f = ev.normalise(c, g, r)
        out.append((ev.meet(X, f), f))
    return out


def _tanh(ev, zs):
    out_t, out_s = [], []
    for Xz, fz in zs:
        Xt = imono(Xz, arb.tanh)
        ft = ev.f_unary(fz, Xz, arb.tanh, isech2)
        Xs = isech2(Xz)
        fs = ev.f_unary(fz, Xz, lambda x: x.sech() ** 2, lambda x: imul(-2 * imono(x, arb.tanh), isech2(x)))
        out_t.append((ev.meet(Xt, ft), ft))
        out_s.append((ev.meet(Xs, fs), fs))
    return out_t, out_s


def mlp_forms(ev, nf, inputs) -> dict:
    layers = [([[arb(float(w)) for w in row] for row in W.reshape(W.shape[0], -1).tolist()],
               [arb(float(x)) for x in b.reshape(-1).tolist()]) for W, b in nf.layers]
    hidden, (WL, bL) = layers[:-1], layers[-1]
    a = inputs
    ss = []
    for W, b in hidden:
        z = _linear(ev, W, b, a)
        a, s = _tanh(ev, z)
        ss.append(s)
    V = _linear(ev, WL, bL, a)[0]
    # backward
    L = len(hidden)
    d = []
    for (Xs, fs), w in zip(ss[L - 1], WL[0]):
        f = ev.f_scale(fs, w)
        d.append((ev.meet(Xs * w, f), f))
    for k in range(L - 2, -1, -1):
        WT = [list(col) for col in zip(*hidden[k + 1][0])]
        q = _linear(ev, WT, None, d)
        d = []
        for (Xs, fs), (Xq, fq) in zip(ss[k], q):
            f = ev.f_mul(fs, Xs, fq, Xq)
            d.append((ev.meet(imul(Xs, Xq), f), f))
    WT0 = [list(col) for col in zip(*hidden[0][0])]
    grad = _linear(ev, WT0, None, d)
    return {"V": V, "grad": grad}
