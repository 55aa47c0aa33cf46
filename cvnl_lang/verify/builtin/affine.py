"""First-order affine (Taylor / mean-value) forms over boxes, evaluated in torch float64.

A form (c, g, r) on a box with float midpoint m and rounded-up half-widths h encloses a function
f as: for every x in the box, f(x) in c + sum_k g_k (x_k - m_k) + [-r, r]; |x_k - m_k| <= h_k.
Operations (all rigorous; ``gamma`` below is a bound of the float rounding of that operation):
  * add: (c1+c2, g1+g2, r1+r2 + gamma)
  * mul: c1 c2 + (c1 g2 + c2 g1).u + R, |R| <= |c1| r2 + |c2| r1 + D1 D2 + gamma where D_i bounds
    |f_i(x) - c_i| on the box (from the tighter of the form itself and the node's enclosure X_i)
  * unary phi (tanh, sech^2, exp, powi, ...) by the mean-value theorem:
    phi(a) = phi(c) + phi'(xi)(a - c), xi in hull(X_a, c), phi'(hull) in [d_m - d_r, d_m + d_r]:
    (phi~(c), d_m g, |d_m| r + d_r D + pad(phi(c)) + gamma)
  * linear map W (exact float64 weights): (W c + b, W g, |W| r + gamma)
Each node's final enclosure is X = (interval enclosure) intersected with the form's range, and X
is what the next nonlinear step linearises over -- products and curvature go to the remainder.

Layout: the slopes' variable axis is axis 1 of g in every form: g is [B, n] for a scalar form
(c, r [B]) and [B, n, H] for a vector form of H values (c, r [B, H]), so that every elementwise
operation on g runs over contiguous rows of H values and a linear map is one matrix product
g @ W.T over B n rows. Half-widths h are [B, n] for scalar forms and [B, n, 1] (``vector_h``)
for vector forms.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch

from cvnl_lang import functions

from . import interval as iv
from .program import Program, compile_program
from .rounding import INF, U, dn, mid_rad, sanitize, up, up_sum

GAM = 2.0 * U


@dataclass
class Aff:
    c: torch.Tensor   # [B] or [B, H]
    g: torch.Tensor   # [B, n] or [B, n, H]: the variable axis is axis 1
    r: torch.Tensor   # like c, >= 0, rigorous


def vector_h(h: torch.Tensor) -> torch.Tensor:
    """Half-widths [B, n] shaped for vector forms: [B, n, 1]."""
    return h.unsqueeze(-1)


def stack_forms(forms: list[Aff]) -> Aff:
    """Scalar forms of the same boxes as one vector form (values on the last axis)."""
    return Aff(torch.stack([f.c for f in forms], -1), torch.stack([f.g for f in forms], -1),
               torch.stack([f.r for f in forms], -1))


def _per_form(x: torch.Tensor) -> torch.Tensor:
    """A per-form tensor (like c) broadcast along the slopes' variable axis."""
    return x.unsqueeze(1)


# Sums over the slopes' variable axis, written as adds of its slices up to this many variables:
# each slice is a whole contiguous row block, and the adds are cheaper than torch's reduction.
# (For two terms the result is the same float as the reduction's.)
SLICE_SUM_MAX = 8


def sum_slopes(x: torch.Tensor) -> torch.Tensor:
    """x.sum(1) over the variable axis."""
    n = x.shape[1]
    if n == 0 or n > SLICE_SUM_MAX:
        return x.sum(1)
    s = x[:, 0]
    for k in range(1, n):
        s = s + x[:, k]
    return s


def dot_h(x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """(x * h).sum(1) for slopes x and half-widths h broadcast to them."""
    n = x.shape[1]
    if n == 0 or n > SLICE_SUM_MAX:
        return (x * h).sum(1)
    s = x[:, 0] * h[:, 0]
    for k in range(1, n):
        s = s + x[:, k] * h[:, k]
    return s


def _mag(c, g, h):
    return c.abs() + dot_h(g.abs(), h)


def a_range(a: Aff, h) -> tuple[torch.Tensor, torch.Tensor]:
    # c is finite (``_fix``); a NaN or infinite radius gives the whole line (posinf too: nan_to_num
    # would otherwise make an infinite radius the largest float)
    s = torch.nan_to_num(up_sum(dot_h(a.g.abs(), h) + a.r, a.g.shape[1] + 1), nan=INF, posinf=INF)
    return sanitize(dn(a.c - s), up(a.c + s))


def intersect(i, j):
    """The meet of two enclosures of the same values; every node's final enclosure passes here,
    so the result is sanitized (never NaN, never inverted)."""
    if i is None:             # no interval enclosure computed: the form's range alone
        return sanitize(*j)
    lo, hi = torch.maximum(i[0], j[0]), torch.minimum(i[1], j[1])
    empty = lo > hi           # impossible mathematically; keep the interval enclosure then
    return sanitize(torch.where(empty, i[0], lo), torch.where(empty, i[1], hi))


def deviation(a: Aff, X) -> torch.Tensor:
    """Upper bound of |f(x) - c| over the box, from the node enclosure X (valid for any c)."""
    d = up(torch.maximum(X[1] - a.c, a.c - X[0]))     # = max(up(.), up(.)): up is monotone
    return torch.nan_to_num(d, nan=INF, posinf=INF, neginf=-INF)   # NaN -> inf, the rest as is


def _fix(c, g, r):
    total = c + r + sum_slopes(g)
    # one reduction first: a finite sum of all of them means every one is finite (an inf or NaN
    # anywhere makes the sum inf or NaN; an overflow only sends us to the exact test)
    if torch.isfinite(total.sum()):
        return Aff(c, g, r)
    bad = ~torch.isfinite(total)   # any NaN or inf among c, r, g
    if bool(bad.any()):
        c = torch.where(bad, 0.0, c)
        g = torch.where(_per_form(bad), 0.0, g)
        r = torch.where(bad, INF, r)
    return Aff(c, g, r)


def from_interval(X) -> Aff:
    """A scalar form with no slopes (X: [B] enclosures)."""
    m, r = mid_rad(X[0], X[1])
    return Aff(m, torch.zeros((m.shape[0], 0), dtype=m.dtype), r)


def a_add(a: Aff, b: Aff, h) -> Aff:
    c, g = a.c + b.c, a.g + b.g
    r = up_sum(a.r + b.r + GAM * (_mag(a.c, a.g, h) + _mag(b.c, b.g, h)), 4)
    return _fix(c, g, r)


def a_neg(a: Aff) -> Aff:
    return Aff(-a.c, -a.g, a.r)


def a_mul(a: Aff, b: Aff, Xa, Xb, h) -> Aff:
    c = a.c * b.c
    ga, gb = _per_form(a.c) * b.g, _per_form(b.c) * a.g
    g = ga + gb
    Da, Db = deviation(a, Xa), deviation(b, Xb)
    rnd = 2 * GAM * (c.abs() + dot_h(ga.abs() + gb.abs(), h))
    r = up_sum(a.c.abs() * b.r + b.c.abs() * a.r + Da * Db + rnd, 4)
    return _fix(c, g, r)


def a_scale(a: Aff, w: torch.Tensor, h) -> Aff:
    """Multiply a vector form by an exact float tensor w [H] (one factor per value)."""
    c, g = a.c * w, a.g * w
    r = up_sum(a.r * w.abs() + GAM * _mag(c, g, h), 2)
    return _fix(c, g, r)


def a_linear(W: torch.Tensor, b: torch.Tensor | None, a: Aff, h) -> Aff:
    """z = W x + b for a vector form a (c [B, m], g [B, n, m], r [B, m]); W exact [H, m]."""
    m = W.shape[1]
    aW = W.abs()
    c = a.c @ W.T + (b if b is not None else 0.0)
    g = a.g @ W.T
    magc = a.c.abs() @ aW.T + (b.abs() if b is not None else 0.0)
    magg = a.g.abs() @ aW.T
    rnd = 2.0 * (m + 2) * U * (magc + dot_h(magg, h))
    r = up_sum(a.r @ aW.T + rnd, m + 2)
    return _fix(c, g, r)


def a_unary(a: Aff, Xa, phi_c_lo, phi_c_hi, dlo, dhi, h) -> Aff:
    """Mean-value form: phi(c) in [phi_c_lo, phi_c_hi], phi' in [dlo, dhi] over hull(Xa, c)."""
    c0, pr = mid_rad(phi_c_lo, phi_c_hi)
    dm, dr = mid_rad(dlo, dhi)
    g = _per_form(dm) * a.g
    D = deviation(a, Xa)
    r = up_sum(pr + dm.abs() * a.r + dr * D + GAM * dot_h(g.abs(), h), 4)
    return _fix(c0, g, r)


def hull_with_center(a: Aff, Xa):
    return torch.minimum(Xa[0], a.c), torch.maximum(Xa[1], a.c)


def _d_tanh(Hx):
    return iv.i_sech2_from_tanh(iv.i_tanh(Hx))


def _d_sech2(Hx):
    t = iv.i_tanh(Hx)
    s = iv.i_sech2_from_tanh(t)
    p = iv.i_mul(t, s)
    return dn(-2.0 * p[1]), up(-2.0 * p[0])


# Enclosures of phi' over a hull written out: 1/x's, and tanh's, whose sech^2 = 1 - tanh^2 is kept
# in [0, 1]; every table function's derivative is otherwise enclosed from its row
# (``table_derivative``).
DERIVATIVE = {"tanh": _d_tanh, "inv": lambda Hx: iv.i_neg(iv.i_inv(iv.i_powi(Hx, 2)))}
# abs is not differentiable at 0: it has its own rule in eval_affine
MEAN_VALUE_OPS = frozenset({"powi", "inv"} | set(functions.names())) - {"abs"}


@lru_cache(maxsize=None)
def _derivative_program(name: str) -> Program:
    import sympy as sp

    t = sp.Symbol("t", real=True)
    return compile_program((t,), [functions.get(name).derivative(sp, t)], {})


def table_derivative(name: str, Hx):
    """An enclosure of phi' over the hull Hx by interval evaluation of the table's derivative
    expression. The mean-value theorem needs phi differentiable on the hull: a hull reaching the
    end of phi's domain gets no enclosure (the derivative expression may be finite beyond it)."""
    prog = _derivative_program(name)
    lo, hi = Hx
    vals, _ = iv.eval_intervals(prog, {}, lo.reshape(-1, 1), hi.reshape(-1, 1))
    dlo, dhi = (v.reshape(lo.shape) for v in vals[prog.outputs[0]])
    m = functions.get(name).monotone
    if m is not None and m.domain_lo is not None:
        bad = lo <= m.domain_lo
        dlo, dhi = torch.where(bad, -INF, dlo), torch.where(bad, INF, dhi)
    return dlo, dhi


def a_func(op: str, a: Aff, Xa, h, n: int | None = None) -> Aff:
    """phi(a) for a named unary op, via the mean-value form."""
    Hx = hull_with_center(a, Xa)
    cc = (a.c, a.c)
    if op == "sech2":
        vc, d = iv.i_sech2_from_tanh(iv.i_tanh(cc)), _d_sech2(Hx)
    elif op == "powi":
        vc = iv.i_powi(cc, n)
        p = iv.i_powi(Hx, n - 1) if n > 2 else Hx
        d = iv.i_scale(p, torch.tensor(float(n), dtype=Hx[0].dtype))
    elif op in MEAN_VALUE_OPS:
        vc = iv.UNARY_I[op](cc)
        d = DERIVATIVE[op](Hx) if op in DERIVATIVE else table_derivative(op, Hx)
    else:
        raise ValueError(op)
    return a_unary(a, Xa, vc[0], vc[1], d[0], d[1], h)


def a_tanh_sech2(z: Aff, Xz, h) -> tuple[Aff, Aff]:
    """Mean-value forms of tanh(z) and sech^2(z) sharing the tanh evaluations."""
    Hx = hull_with_center(z, Xz)
    tc = iv.i_tanh((z.c, z.c))
    tH = iv.i_tanh(Hx)
    sc = iv.i_sech2_from_tanh(tc)
    sH = iv.i_sech2_from_tanh(tH)
    p = iv.i_mul(tH, sH)
    t = a_unary(z, Xz, tc[0], tc[1], sH[0], sH[1], h)
    s = a_unary(z, Xz, sc[0], sc[1], dn(-2.0 * p[1]), up(-2.0 * p[0]), h)
    return t, s


def a_tanh(z: Aff, Xz, h) -> Aff:
    """The mean-value form of tanh(z) alone (the same form as a_tanh_sech2's first)."""
    Hx = hull_with_center(z, Xz)
    tc = iv.i_tanh((z.c, z.c))
    sH = iv.i_sech2_from_tanh(iv.i_tanh(Hx))
    return a_unary(z, Xz, tc[0], tc[1], sH[0], sH[1], h)


def a_mlp(layers, x: Aff, st: dict, h, need_grad: bool = True) -> dict:
    """Affine forward/backward pass of a tanh MLP, intersecting with the interval states ``st``.
    ``need_grad`` False: the forward pass alone (the result has V only)."""
    hidden, (WL, bL) = layers[:-1], layers[-1]
    hv = vector_h(h)
    out = {"s": [], "Xs": []}
    a = x
    for k, (W, b) in enumerate(hidden):
        z = a_linear(W, b, a, hv)
        Xz = intersect(st["z"][k] if st else None, a_range(z, hv))
        if not need_grad:
            a = a_tanh(z, Xz, hv)
            continue
        t, s = a_tanh_sech2(z, Xz, hv)
        out["s"].append(s)
        out["Xs"].append(intersect(st["s"][k] if st else None, a_range(s, hv)))
        a = t
    V = a_linear(WL, bL, a, hv)
    if not need_grad:
        return {"V": V}
    L = len(hidden)
    d = a_scale(out["s"][L - 1], WL[0], hv)
    for k in range(L - 2, -1, -1):
        q = a_linear(hidden[k + 1][0].T.contiguous(), None, d, hv)
        Xq = intersect(st["q"][k] if st else None, a_range(q, hv))
        d = a_mul(out["s"][k], q, out["Xs"][k], Xq, hv)
    grad = a_linear(hidden[0][0].T.contiguous(), None, d, hv)
    return {"V": V, "grad": grad, "s": out["s"], "Xs": out["Xs"]}


def a_push_forward(layers, state: dict, t: Aff, h) -> Aff:
    """grad V . t as the direction pushed forward: u_0 = t, u_k = s_k * (W_k u_(k-1)), W_L u_L
    (``state``: a_mlp's result for the same boxes; t: a vector form of the n directions)."""
    hv = vector_h(h)
    u = t
    for k, (W, _b) in enumerate(layers[:-1]):
        w = a_linear(W, None, u, hv)
        u = a_mul(state["s"][k], w, state["Xs"][k], a_range(w, hv), hv)
    return _pick(a_linear(layers[-1][0], None, u, hv), 0)


def a_partials_dot(state: dict, t: Aff, Xt, Xgrad, h) -> Aff:
    """grad V . t as the sum of the partials' forms times t's (Xt, Xgrad: their enclosures)."""
    acc = None
    for k in range(t.c.shape[1]):
        term = a_mul(_pick(state["grad"], k), _pick(t, k), (Xgrad[0][:, k], Xgrad[1][:, k]),
                     (Xt[0][:, k], Xt[1][:, k]), h)
        acc = term if acc is None else a_add(acc, term, h)
    return acc


def a_mlp_dir(layers, state: dict, t: Aff, Xt, Xgrad, h) -> tuple[Aff, tuple]:
    """Form and enclosure of grad V . t: both forms above are valid; the enclosure is the
    intersection of their ranges and the form passed on is, per box, the one of smaller range.
    (The push forward is much tighter on small boxes: the partials of a trained net vary strongly
    and together, and their separate remainders add up, while their combination along f varies
    little; on large boxes the partials' sum can be the tighter one.)"""
    fwd, acc = a_push_forward(layers, state, t, h), a_partials_dot(state, t, Xt, Xgrad, h)
    rf, ra = a_range(fwd, h), a_range(acc, h)
    use_fwd = (rf[1] - rf[0]) < (ra[1] - ra[0])
    form = Aff(torch.where(use_fwd, fwd.c, acc.c), torch.where(_per_form(use_fwd), fwd.g, acc.g),
               torch.where(use_fwd, fwd.r, acc.r))
    return form, intersect(rf, ra)


def _pick(a: Aff, k: int) -> Aff:
    return Aff(a.c[:, k], a.g[:, :, k], a.r[:, k])


def eval_affine(prog: Program, weights, lo, hi, ivals, istates, want: list[int], forms_out: list | None = None):
    """Refined enclosures (lo, hi) of the nodes in ``want`` over the boxes [lo, hi] ([B, n]).

    ``ivals``/``istates`` are the interval pass results for the same boxes (None: skip the
    intersection with them; every enclosure is then the form's own range, equally rigorous);
    if ``forms_out`` is a list, the affine forms of the ``want`` nodes are appended to it."""
    if ivals is None:
        ivals = [None] * len(prog.nodes)
        istates = {}
    B, n = lo.shape
    m, h = mid_rad(lo, hi)
    forms: list = []
    X: list = []
    mstates: dict[int, dict] = {}
    for i, nd in enumerate(prog.nodes):
        op, A = nd.op, nd.args
        if op == "var":
            g = torch.zeros((B, n), dtype=lo.dtype)
            g[:, nd.data] = 1.0
            f = Aff(m[:, nd.data], g, torch.zeros(B, dtype=lo.dtype))
        elif op == "const":
            clo, chi = torch.full((B,), nd.data[0], dtype=lo.dtype), torch.full((B,), nd.data[1], dtype=lo.dtype)
            cm, cr = mid_rad(clo, chi)
            f = Aff(cm, torch.zeros((B, n), dtype=lo.dtype), cr)
        elif op == "add":
            f = a_add(forms[A[0]], forms[A[1]], h)
        elif op == "neg":
            f = a_neg(forms[A[0]])
        elif op == "mul":
            f = a_mul(forms[A[0]], forms[A[1]], X[A[0]], X[A[1]], h)
        elif op in MEAN_VALUE_OPS:
            f = a_func(op, forms[A[0]], X[A[0]], h, nd.data)
        elif op == "abs":
            Xa = X[A[0]]
            fa = forms[A[0]]
            pos, neg = Xa[0] >= 0, Xa[1] <= 0
            fb = from_interval(iv.i_abs(Xa))
            fb = Aff(fb.c, torch.zeros((B, n), dtype=lo.dtype), fb.r)
            sel = lambda p, q, r_: torch.where(_per_form(pos) if p.dim() == 2 else pos, p,
                                               torch.where(_per_form(neg) if p.dim() == 2 else neg, q, r_))
            f = Aff(sel(fa.c, -fa.c, fb.c), sel(fa.g, -fa.g, fb.g), sel(fa.r, fa.r, fb.r))
        elif op == "mlp":
            x = stack_forms([forms[j] for j in A])
            mstates[i] = a_mlp(weights[i], x, istates.get(i), h, prog.grad_used(i))
            forms.append(None), X.append(None)
            continue
        elif op == "mlp_out":
            stt = mstates[A[0]]
            f = _pick(stt["V"], 0) if nd.data == 0 else _pick(stt["grad"], nd.data - 1)
        elif op == "mlp_dir":
            stt = mstates[A[0]]
            dirs = A[1:]
            t = stack_forms([forms[j] for j in dirs])
            Xt = (torch.stack([X[j][0] for j in dirs], 1), torch.stack([X[j][1] for j in dirs], 1))
            ist = istates.get(A[0])
            Xg = intersect(ist["grad"] if ist else None, a_range(stt["grad"], vector_h(h)))
            f, Xd = a_mlp_dir(weights[A[0]], stt, t, Xt, Xg, h)
            forms.append(f)
            X.append(intersect(ivals[i], Xd))  # Xd already lies in the range of f
            continue
        else:
            raise ValueError(op)
        forms.append(f)
        X.append(intersect(ivals[i], a_range(f, h)))
    if forms_out is not None:
        forms_out.extend(forms[k] for k in want)
    return [X[k] for k in want]
