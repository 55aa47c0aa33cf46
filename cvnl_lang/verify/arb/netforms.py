"""Affine forms of a tanh MLP and of its directional derivative over a batch of leaves (arb).

The leaves are the columns of ball matrices, so each layer's linear map is a few ``arb_mat``
products done in C: z = [W | b] [c ; 1] for the centres, W g_k for each slope, |W| r for the
remainders. Then the centres are made exact (their radii move into r, also a matrix operation)
and tanh acts elementwise on object arrays (``forms`` explains the forms).

tanh, with z = c + d, c exact and |d| <= w (w = sum_k |g_k| + r), by Taylor's theorem around c,
T = tanh c, s = 1 - T^2 = tanh' c, tanh'' = -2 T s and |tanh'''| = |(sech^2)''| <= 2:
    tanh z = T + s d + e,   |e| <= |T s| w^2 + w^3 / 3,
so the form of tanh z is (T, s g, s r + e). A wide neuron (w > ROBUST_WIDTH) also gets the mean
value form tanh z = T + S d, S the range of sech^2 on [c - w, c + w] (from tanh at the two ends),
form (T, S g, |S| r), which is kept where its width is the smaller.

sech^2 z (for the derivative), with s' = -2 T s, s'' = -2 s (1 - 3 T^2) and |s'''| <= 32 / (3 sqrt 3)
< 6.2 (|t (1 - t^2)| <= 2 / (3 sqrt 3) and |2 - 3 t^2| <= 2 for t = tanh in [-1, 1]):
    sech^2 z = s + s' d + f,   |f| <= F = (|s''| / 2) w^2 + (31/30) w^3,   |sech^2 z - s| <= |s'| w + F;
or, on a wide neuron where it is tighter, sech^2 z = s + D d with D in -2 [tanh] S (the ranges on
the hull), F = 0 and |sech^2 z - s| <= min(|D| w, |S - s|).

The directional derivative grad V . t is pushed forward layer by layer: u_0 = t,
v_k = W_k u_(k-1), u_k = sech^2(z_k) v_k, and W_L u_L at the end. With v = cv + gv.u + ev,
|ev| <= rv, |v - cv| <= wv, writing sech^2 z = s + ds d + f and dev >= |sech^2 z - s| as above:
    u = s cv + (s gv + ds cv g).u + e,   |e| <= s rv + |ds cv| r + dev wv + F |cv|.
"""
from __future__ import annotations

import weakref

import flint
import numpy as np

from .forms import ONE, ZERO, Form

arb = flint.arb
arb_mat = flint.arb_mat
THIRD = ONE / 3
SECH2_CUBIC = arb(31) / 30       # >= 32 / (3 sqrt 3) / 6
MINUS_TWO, TWO, THREE = arb(-2), arb(2), arb(3)
ROBUST_WIDTH = arb(1) / 4        # neurons wider than this also try the mean value form


def _mat(a: np.ndarray) -> arb_mat:
    rows, cols = a.shape
    return arb_mat(rows, cols, a.reshape(-1).tolist())


def _arr(M: arb_mat) -> np.ndarray:
    return np.fromiter(M.entries(), dtype=object, count=M.nrows() * M.ncols()).reshape(M.nrows(), M.ncols())


class Layer:
    """One layer's exact weights as ball matrices: [W | b], W and |W|."""

    def __init__(self, W: np.ndarray, b: np.ndarray):
        W = np.asarray(W, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64).reshape(-1)
        rows, cols = W.shape
        self.Wb = arb_mat(rows, cols + 1, [float(x) for x in np.hstack([W, b[:, None]]).reshape(-1)])
        self.W = arb_mat(rows, cols, [float(x) for x in W.reshape(-1)])
        self.absW = arb_mat(rows, cols, [float(x) for x in np.abs(W).reshape(-1)])


_LAYERS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def layers_of(nf) -> list[Layer]:
    """The network's layers as exact ball matrices, built once per network (exact at any precision)."""
    hit = _LAYERS.get(nf)
    if hit is None:
        hit = _LAYERS[nf] = [Layer(W, b) for W, b in nf.layers]
    return hit


class HiddenState:
    """What the derivative push needs from the forward pass at one hidden layer: the exact centres'
    tanh T and sech^2 s, the pre-activation's slopes g (n, N, B), remainder r and width w; and,
    for the neurons whose width exceeds ROBUST_WIDTH, the ranges of tanh and sech^2 on the hull."""
    __slots__ = ("T", "s", "Ts", "g", "r", "w", "w2", "wide", "_dsech")

    def __init__(self, T, s, Ts, g, r, w, w2, wide):
        self.T, self.s, self.Ts, self.g, self.r, self.w, self.w2, self.wide = T, s, Ts, g, r, w, w2, wide
        self._dsech = None

    def dsech(self):
        """(ds, dev, F) with sech^2 z = s + ds d + f, |f| <= F, |sech^2 z - s| <= dev: Taylor
        (ds = s'), or on wide neurons where it is tighter the mean value form (ds the range of
        s' on the hull, F = 0, dev from the range of sech^2 there)."""
        if self._dsech is None:
            ds = self.Ts * MINUS_TWO
            curv = np.abs(self.s * (self.s * THREE - TWO))          # |s''| / 2 = |s (1 - 3 T^2)|
            F = self.w2 * (curv + self.w * SECH2_CUBIC)
            dev = np.abs(ds) * self.w + F
            idx, tr, S = self.wide
            fds, fdev, fF = ds.reshape(-1), dev.reshape(-1), F.reshape(-1)
            fs, fw = self.s.reshape(-1), self.w.reshape(-1)
            for i, t_range, S_range in zip(idx, tr, S):
                slope = MINUS_TWO * t_range * S_range
                bound = (slope.abs_upper() * fw[i]).min((S_range - fs[i]).abs_upper())
                if bound < fdev[i]:
                    fds[i], fdev[i], fF[i] = slope, bound, ZERO
            self._dsech = (ds, dev, F)
        return self._dsech


class NetState:
    __slots__ = ("value", "hidden", "layers")

    def __init__(self, value: Form, hidden: list[HiddenState], layers: list[Layer]):
        self.value, self.hidden, self.layers = value, hidden, layers


def _input_mats(forms: list[Form], n: int, with_ones: bool):
    C = np.stack([f.c for f in forms])
    if with_ones:
        C = np.vstack([C, np.full((1, C.shape[1]), ONE, dtype=object)])
    G = [np.stack([f.g[k] for f in forms]) for k in range(n)]
    R = np.stack([f.r for f in forms])
    return _mat(C), [_mat(x) for x in G], _mat(R)


def _hull_ranges(c: arb, w: arb):
    """Ranges of tanh and of sech^2 = 1 - tanh^2 on [c - w, c + w] (tanh is increasing)."""
    W = w.upper()
    t_range = (c - W).tanh().union((c + W).tanh())
    t_min = ZERO if t_range.contains(ZERO) else t_range.abs_lower()
    t_max = t_range.abs_upper()
    return t_range, (ONE - t_max * t_max).union(ONE - t_min * t_min)


def _tanh_layer(c, g, r, n: int):
    """Forms of tanh z for the pre-activation forms (c exact, g, r); and the layer's HiddenState.
    Taylor (slope s, remainder e) unless, on a wide neuron, the mean value form over the hull
    (slope S, the range of sech^2 there; no further remainder) gives the smaller width."""
    T = _tanh(c)
    s = ONE - T * T
    Ts = T * s
    w = np.abs(g).sum(axis=0) + r
    w2 = w * w
    e = w2 * (np.abs(Ts) + w * THIRD)
    slope, abs_slope = s, s
    idx = np.flatnonzero(np.asarray(w > ROBUST_WIDTH, dtype=bool).reshape(-1))
    fc, fw, fs, fe = c.reshape(-1), w.reshape(-1), s.reshape(-1), e.reshape(-1)
    t_ranges, S_ranges = [], []
    if idx.size:
        slope, abs_slope, e = s.copy(), s.copy(), e.copy()
        fslope, fabs, fe = slope.reshape(-1), abs_slope.reshape(-1), e.reshape(-1)
        for i in idx:
            t_range, S = _hull_ranges(fc[i], fw[i])
            t_ranges.append(t_range)
            S_ranges.append(S)
            aS = abs(S)
            if aS * fw[i] < fs[i] * fw[i] + fe[i]:
                fslope[i], fabs[i], fe[i] = S, aS, ZERO
    state = HiddenState(T, s, Ts, g, r, w, w2, (idx, t_ranges, S_ranges))
    return T, [g[k] * slope for k in range(n)], abs_slope * r + e, state


def forward(nf, inputs: list[Form], n: int) -> NetState:
    """Forms of V = W_L tanh(... tanh(W_0 x + b_0) ...) + b_L over the batch, and the hidden states."""
    layers = layers_of(nf)
    C, G, R = _input_mats(inputs, n, with_ones=True)
    hidden = []
    for L in layers[:-1]:
        Zc = L.Wb * C
        c = Zc.mid()
        Zr = L.absW * R + (Zc - c)
        g = np.stack([_arr(L.W * Gk) for Gk in G])
        T, g_out, r_out, state = _tanh_layer(_arr(c), g, _arr(Zr), n)
        hidden.append(state)
        C = _mat(np.vstack([T, np.full((1, T.shape[1]), ONE, dtype=object)]))
        G = [_mat(x) for x in g_out]
        R = _mat(r_out)
    out = layers[-1]
    value = Form(_arr(out.Wb * C)[0], np.stack([_arr(out.W * Gk)[0] for Gk in G]), _arr(out.absW * R)[0])
    return NetState(value, hidden, layers)


def push(state: NetState, directions: list[Form], n: int) -> Form:
    """Form of grad V . t over the batch (t: one form per network input)."""
    C, G, R = _input_mats(directions, n, with_ones=False)
    for L, h in zip(state.layers, state.hidden):
        cv, rv = _arr(L.W * C), _arr(L.absW * R)
        gv = np.stack([_arr(L.W * Gk) for Gk in G])
        ds, dev, F = h.dsech()
        ds_cv = ds * cv
        wv = np.abs(gv).sum(axis=0) + rv
        C = _mat(h.s * cv)
        G = [_mat(gv[k] * h.s + h.g[k] * ds_cv) for k in range(n)]
        R = _mat(h.s * rv + np.abs(ds_cv) * h.r + dev * wv + F * np.abs(cv))
    out = state.layers[-1]
    return Form(_arr(out.W * C)[0], np.stack([_arr(out.W * Gk)[0] for Gk in G]), _arr(out.absW * R)[0])


_tanh = np.frompyfunc(arb.tanh, 1, 1)
