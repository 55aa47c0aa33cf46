"""Affine forms of a tanh MLP's value and gradient in arb (forward pass, then backward pass), and
of a directional derivative grad V . t pushed forward through the layers.

Hidden layers z_k = W_k a_{k-1} + b_k, a_k = tanh(z_k), s_k = sech^2(z_k); V = W_L a + b_L;
grad = W_0^T (s_0 * W_1^T (s_1 * ... W_L^T)). Each quantity has a ball X and a form, exactly as
for scalar expressions in ``evaluate``.
"""
from __future__ import annotations

import weakref

import flint

from .elementary import imono, imul, isech2

arb = flint.arb
arb_mat = flint.arb_mat


def _mats(W):
    rows = W.reshape(W.shape[0], -1).tolist()
    flat = [float(w) for row in rows for w in row]
    return (arb_mat(len(rows), len(rows[0]), flat), arb_mat(len(rows), len(rows[0]), [abs(w) for w in flat]))


def _linear(ev, W, b, xs):
    """z = W x + b for a list xs of (X, Form); W = (arb_mat, |W| arb_mat), b an arb_mat column or None.

    Ball matrix products do the work in C: the ball product W X is the interval image of X, the
    centres and slopes go through one product W [c | g], the remainders through |W| r."""
    Wm, aW = W
    m, n = len(xs), ev.n
    X = arb_mat(m, 1, [x for x, _ in xs])
    C = arb_mat(m, 1 + n, [v for _, f in xs for v in [f.c] + list(f.g)])
    R = arb_mat(m, 1, [f.r for _, f in xs])
    XZ, CZ, RZ = Wm * X, Wm * C, aW * R
    out = []
    for i in range(Wm.nrows()):
        bi = b[i, 0] if b is not None else arb(0)
        f = ev.normalise(CZ[i, 0] + bi, [CZ[i, 1 + k] for k in range(n)], RZ[i, 0])
        out.append((ev.meet(XZ[i, 0] + bi, f), f))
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


_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _prepared(nf):
    """Exact arb matrices of a network's weights (cached per NeuralFunction and precision)."""
    key = flint.ctx.prec
    hit = _CACHE.get(nf)
    if hit is not None and hit[0] == key:
        return hit[1]
    hidden = [(_mats(W), arb_mat(len(b.reshape(-1)), 1, [float(x) for x in b.reshape(-1).tolist()]))
              for W, b in nf.layers[:-1]]
    WL_np, bL_np = nf.layers[-1]
    prep = {"hidden": hidden, "WL": _mats(WL_np), "bL": arb_mat(1, 1, [float(bL_np.reshape(-1)[0])]),
            "wl_row": [arb(float(w)) for w in WL_np.reshape(-1).tolist()],
            "WT": [_transpose(W) for W, _ in nf.layers[:-1]]}
    _CACHE[nf] = (key, prep)
    return prep


def mlp_forms(ev, nf, inputs) -> dict:
    P = _prepared(nf)
    hidden, WL, bL, wl_row = P["hidden"], P["WL"], P["bL"], P["wl_row"]
    a = inputs
    ss = []
    for W, b in hidden:
        z = _linear(ev, W, b, a)
        a, s = _tanh(ev, z)
        ss.append(s)
    V = _linear(ev, WL, bL, a)[0]
    L = len(hidden)
    d = []
    for (Xs, fs), w in zip(ss[L - 1], wl_row):
        f = ev.f_scale(fs, w)
        d.append((ev.meet(Xs * w, f), f))
    for k in range(L - 2, -1, -1):
        q = _linear(ev, P["WT"][k + 1], None, d)
        d = []
        for (Xs, fs), (Xq, fq) in zip(ss[k], q):
            f = ev.f_mul(fs, Xs, fq, Xq)
            d.append((ev.meet(imul(Xs, Xq), f), f))
    grad = _linear(ev, P["WT"][0], None, d)
    return {"V": V, "grad": grad, "s": ss}


def mlp_dir_forms(ev, nf, state, ts):
    """(ball, form) of grad V . t pushed forward: u_0 = t, u_k = s_k * (W_k u_(k-1)), W_L u_L;
    ``state`` is mlp_forms' result for the same box, ts the direction's (ball, form) pairs."""
    P = _prepared(nf)
    u = ts
    for k, (W, _b) in enumerate(P["hidden"]):
        w = _linear(ev, W, None, u)
        u = []
        for (Xs, fs), (Xw, fw) in zip(state["s"][k], w):
            f = ev.f_mul(fs, Xs, fw, Xw)
            u.append((ev.meet(imul(Xs, Xw), f), f))
    return _linear(ev, P["WL"], None, u)[0]


def _transpose(W):
    return _mats(W.reshape(W.shape[0], -1).T.copy())
