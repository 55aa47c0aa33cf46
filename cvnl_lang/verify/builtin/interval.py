"""Interval evaluation of a Program on a batch of boxes (the cheap filter).

Each node gets an enclosure [lo, hi] (float64 tensors of shape [B]) valid for every point of
its box; operations round outward (see ``rounding``). An ``mlp`` node keeps its per-layer
enclosures (pre-activations z, tanh t, sech^2 s, back-propagated q and delta) because the affine
pass reuses them to tighten its mean-value linearisations.
"""
from __future__ import annotations

import math

import torch

from cvnl_lang import functions

from .program import Program
from .rounding import F64, INF, dn, lib_dn, lib_up, mid_rad, sanitize, up, up_sum

HALF_PI = math.pi / 2


def i_add(a, b):
    lo, hi = dn(a[0] + b[0]), up(a[1] + b[1])
    both_nonneg = (a[0] >= 0) & (b[0] >= 0)   # a sum of non-negatives is non-negative
    lo = torch.where(both_nonneg, lo.clamp(min=0.0), lo)
    return sanitize(lo, hi)


def i_neg(a):
    return -a[1], -a[0]


def i_mul(a, b):
    p00, p01, p10, p11 = a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]
    # torch.minimum/maximum propagate NaN: a NaN product (0 * inf) makes both ends NaN, which
    # sanitize turns into the whole line
    pmin = torch.minimum(torch.minimum(p00, p01), torch.minimum(p10, p11))
    pmax = torch.maximum(torch.maximum(p00, p01), torch.maximum(p10, p11))
    lo, hi = sanitize(dn(pmin), up(pmax))
    both_nonneg = (a[0] >= 0) & (b[0] >= 0)
    return torch.where(both_nonneg, lo.clamp(min=0.0), lo), hi


def i_scale(a, w: torch.Tensor):
    """Interval times an exact float tensor w (broadcast)."""
    p, q = a[0] * w, a[1] * w
    return sanitize(dn(torch.minimum(p, q)), up(torch.maximum(p, q)))


def _pow_pad(x, n):
    return x.abs() * (2.0 * (n + 4) * 2.0 ** -53) + 2.0 ** -1000


def i_powi(a, n: int):
    lo, hi = a
    if n % 2 == 1:
        pl, ph = torch.pow(lo, n), torch.pow(hi, n)
        return sanitize(dn(pl - _pow_pad(pl, n)), up(ph + _pow_pad(ph, n)))
    alo, ahi = lo.abs(), hi.abs()
    # the smallest |x| on [lo, hi] is max(lo, -hi, 0): lo (lo >= 0), -hi (hi <= 0), else 0
    mn = torch.maximum(lo, -hi).clamp(min=0.0)
    mx = torch.maximum(alo, ahi)
    pl, ph = torch.pow(mn, n), torch.pow(mx, n)
    return sanitize(dn(pl - _pow_pad(pl, n)).clamp(min=0.0), up(ph + _pow_pad(ph, n)))


def i_inv(a):
    lo, hi = a
    ok = (lo > 0) | (hi < 0)
    rlo, rhi = dn(1.0 / hi), up(1.0 / lo)
    return torch.where(ok, rlo, -INF), torch.where(ok, rhi, INF)


def i_monotone(a, fn, lo_clamp=None, hi_clamp=None, domain_lo=None, strict=False):
    lo, hi = a
    if lo is hi:        # a point: the library function once
        v = fn(lo)
        rlo, rhi = lib_dn(v), lib_up(v)
    else:
        rlo, rhi = lib_dn(fn(lo)), lib_up(fn(hi))
    if lo_clamp is not None or hi_clamp is not None:   # one clamp is the same as both in turn
        rlo, rhi = rlo.clamp(min=lo_clamp, max=hi_clamp), rhi.clamp(min=lo_clamp, max=hi_clamp)
    if domain_lo is not None:   # outside the domain anywhere in the box: no enclosure
        bad = (lo <= domain_lo) if strict else (lo < domain_lo)
        rlo, rhi = torch.where(bad, -INF, rlo), torch.where(bad, INF, rhi)
    return sanitize(rlo, rhi)


def monotone_enclosure(row: functions.Function):
    """The enclosure of a non-decreasing table function from the two ends of each box: the library
    values rounded outward, clamped to the row's range, and no enclosure where the box leaves the
    domain (``functions.Monotone``)."""
    fn, m = getattr(torch, row.torch), row.monotone

    def enclose(a):
        return i_monotone(a, fn, m.range_lo, m.range_hi, m.domain_lo, m.strict)

    enclose.__name__ = enclose.__qualname__ = f"i_{row.name}"
    return enclose


# pi/2 lies strictly between these two consecutive floats (math.pi is below pi by ~1.2e-16)
HALF_PI_DN = HALF_PI
HALF_PI_UP = math.nextafter(HALF_PI, math.inf)
# beyond this magnitude (or at a non-finite end) multiples of pi/2 are not located: a box there
# counts as holding every pole and extremum
PERIODIC_ARG_LIMIT = 1e6


def _contains_half_pi_multiple(lo, hi, residue: int, modulus: int):
    """Does [lo, hi] possibly contain m pi/2 for an integer m = residue (mod modulus)?

    Such m satisfy lo / (pi/2) <= m <= hi / (pi/2). With pi/2 strictly between the floats
    HALF_PI_DN and HALF_PI_UP, each quotient lies between its two float quotients; one outward
    step covers their rounding, so every candidate m lies in [ceil(q_lo), floor(q_hi)] of the
    widened bounds (integers, exact as floats here) and a miss is a proved miss. Ends that are
    not finite or too large count as hits."""
    q_lo = dn(torch.minimum(lo / HALF_PI_DN, lo / HALF_PI_UP))
    q_hi = up(torch.maximum(hi / HALF_PI_DN, hi / HALF_PI_UP))
    first = torch.ceil(q_lo)
    first = first + torch.remainder(residue - first, modulus)   # the smallest candidate >= q_lo
    far = ~(torch.isfinite(lo) & torch.isfinite(hi)) | (lo.abs() > PERIODIC_ARG_LIMIT) | \
        (hi.abs() > PERIODIC_ARG_LIMIT)
    return far | (first <= torch.floor(q_hi))


def i_sin(a, shift=0.0):
    """sin(x + shift) for shift 0 (sin) or pi/2 (cos)."""
    lo, hi = a
    fn = (lambda x: torch.sin(x)) if shift == 0.0 else (lambda x: torch.cos(x))
    v1, v2 = fn(lo), fn(hi)
    rlo, rhi = lib_dn(torch.minimum(v1, v2)), lib_up(torch.maximum(v1, v2))
    # maxima of sin at m pi/2 with m = 1 (mod 4), minima at m = 3; cos: m = 0 and m = 2
    quarter = 0 if shift == 0.0 else 1
    has_max = _contains_half_pi_multiple(lo, hi, (1 - quarter) % 4, 4)
    has_min = _contains_half_pi_multiple(lo, hi, (3 - quarter) % 4, 4)
    wide = (hi - lo) >= 2 * math.pi
    rhi = torch.where(has_max | wide, 1.0, rhi.clamp(max=1.0))
    rlo = torch.where(has_min | wide, -1.0, rlo.clamp(min=-1.0))
    return sanitize(rlo, rhi)


def i_cos(a):
    return i_sin(a, HALF_PI)


def i_tan(a):
    lo, hi = a
    pole = _contains_half_pi_multiple(lo, hi, 1, 2) | ((hi - lo) >= math.pi)
    rlo, rhi = lib_dn(torch.tan(lo)), lib_up(torch.tan(hi))
    return sanitize(torch.where(pole, -INF, rlo), torch.where(pole, INF, rhi))


def i_abs(a):
    lo, hi = a
    mn = torch.where((lo <= 0) & (hi >= 0), torch.zeros_like(lo), torch.minimum(lo.abs(), hi.abs()))
    return mn, torch.maximum(lo.abs(), hi.abs())


def i_sech2_from_tanh(t):
    """s = 1 - t^2 over a tanh enclosure t (s in [0, 1])."""
    t2 = i_powi(t, 2)
    return dn(1.0 - t2[1]).clamp(0.0, 1.0), up(1.0 - t2[0]).clamp(0.0, 1.0)


def i_linear(W: torch.Tensor, b: torch.Tensor | None, x):
    """z = W x + b for interval vectors x ([B, m]) and an exact float matrix W ([H, m])."""
    m, r = mid_rad(x[0], x[1])
    aW = W.abs()
    zc = m @ W.T + (b if b is not None else 0.0)
    mag = m.abs() @ aW.T + (b.abs() if b is not None else 0.0)
    zr = up_sum(r @ aW.T + mag * (2.0 * (W.shape[1] + 2) * 2.0 ** -53), W.shape[1] + 1)
    return sanitize(dn(zc - zr), up(zc + zr))


def i_mlp(nf_weights, x, need_grad: bool = True):
    """Forward and backward interval pass of a tanh MLP; returns the per-layer state.
    ``need_grad`` False: the forward pass alone (state z, t and V; no s, q, d or grad)."""
    layers = nf_weights
    hidden, (WL, bL) = layers[:-1], layers[-1]
    st = {"z": [], "t": [], "s": [], "q": [], "d": []}
    a = x
    for W, b in hidden:
        z = i_linear(W, b, a)
        t = i_tanh(z)
        st["z"].append(z), st["t"].append(t)
        if need_grad:
            st["s"].append(i_sech2_from_tanh(t))
        a = t
    st["V"] = i_linear(WL, bL, a)
    if not need_grad:
        return st
    L = len(hidden)
    st["q"], st["d"] = [None] * L, [None] * L
    q = None
    for k in range(L - 1, -1, -1):
        if k == L - 1:
            d = i_scale(st["s"][k], WL[0])
        else:
            q = i_linear(hidden[k + 1][0].T.contiguous(), None, st["d"][k + 1])
            st["q"][k] = q
            d = i_mul(st["s"][k], q)
        st["d"][k] = d
    st["grad"] = i_linear(hidden[0][0].T.contiguous(), None, st["d"][0])
    return st


def i_mlp_dir(nf_weights, st, t):
    """Enclosure of grad V . t from the mlp state ``st`` of the same boxes and the direction
    enclosures t = (lo [B, n], hi [B, n]): the intersection of the forward push
    t -> s_k * (W_k t) through the layers and the sum of the partials' enclosures times t."""
    hidden, (WL, _bL) = nf_weights[:-1], nf_weights[-1]
    u = t
    for k, (W, _b) in enumerate(hidden):
        u = i_mul(st["s"][k], i_linear(W, None, u))
    fwd = i_linear(WL, None, u)
    fwd = (fwd[0][:, 0], fwd[1][:, 0])
    g = st["grad"]
    acc = None
    for k in range(t[0].shape[1]):
        term = i_mul((g[0][:, k], g[1][:, k]), (t[0][:, k], t[1][:, k]))
        acc = term if acc is None else i_add(acc, term)
    lo, hi = torch.maximum(fwd[0], acc[0]), torch.minimum(fwd[1], acc[1])
    bad = lo > hi  # impossible mathematically (both enclose the same value); keep one then
    return torch.where(bad, acc[0], lo), torch.where(bad, acc[1], hi)


# The table functions that are not monotone, each with its own enclosure; every other one is
# enclosed from its Monotone row.
DEDICATED = {"sin": i_sin, "cos": i_cos, "tan": i_tan, "abs": i_abs}
UNARY_I = {"neg": i_neg, "inv": i_inv,
           **{f.name: monotone_enclosure(f) if f.monotone is not None else DEDICATED[f.name] for f in functions.TABLE}}
i_tanh = UNARY_I["tanh"]   # also the networks' activation (i_mlp, and the affine pass)


def eval_intervals(prog: Program, weights, lo: torch.Tensor, hi: torch.Tensor):
    """Enclosures of every node over the boxes [lo, hi] ([B, n]). ``weights`` maps mlp node -> layers.

    Returns (vals, mlp_states): vals[i] is (lo, hi) of node i (None for mlp nodes)."""
    vals: list = []
    states: dict[int, dict] = {}
    for i, nd in enumerate(prog.nodes):
        op = nd.op
        if op == "var":
            v = (lo[:, nd.data], hi[:, nd.data])
        elif op == "const":
            v = (torch.full((lo.shape[0],), nd.data[0], dtype=F64), torch.full((lo.shape[0],), nd.data[1], dtype=F64))
        elif op == "add":
            v = i_add(vals[nd.args[0]], vals[nd.args[1]])
        elif op == "mul":
            v = i_mul(vals[nd.args[0]], vals[nd.args[1]])
        elif op == "powi":
            v = i_powi(vals[nd.args[0]], nd.data)
        elif op in UNARY_I:
            v = UNARY_I[op](vals[nd.args[0]])
        elif op == "mlp":
            x = (torch.stack([vals[j][0] for j in nd.args], 1), torch.stack([vals[j][1] for j in nd.args], 1))
            states[i] = i_mlp(weights[i], x, prog.grad_used(i))
            v = None
        elif op == "mlp_out":
            st = states[nd.args[0]]
            if nd.data == 0:
                v = (st["V"][0][:, 0], st["V"][1][:, 0])
            else:
                v = (st["grad"][0][:, nd.data - 1], st["grad"][1][:, nd.data - 1])
        elif op == "mlp_dir":
            t = (torch.stack([vals[j][0] for j in nd.args[1:]], 1), torch.stack([vals[j][1] for j in nd.args[1:]], 1))
            v = i_mlp_dir(weights[nd.args[0]], states[nd.args[0]], t)
        else:
            raise ValueError(f"unknown op {op}")
        vals.append(v)
    return vals, states
