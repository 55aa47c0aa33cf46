"""Binds an Obligation to a compiled Program and encloses goal and constraints on box batches."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import torch

from cvnl_lang.compiler.obligation import Obligation

from . import affine, interval
from .points import point_estimates
from .program import compile_program, fraction_enclosure
from .rounding import F64, sanitize


def _layers_tensors(nf) -> list[tuple[torch.Tensor, torch.Tensor]]:
    out = []
    for W, b in nf.layers:
        W = torch.as_tensor(np.asarray(W, dtype=np.float64), dtype=F64)
        b = torch.as_tensor(np.asarray(b, dtype=np.float64), dtype=F64).reshape(-1)
        out.append((W.reshape(W.shape[0], -1), b))
    return out


class Evaluator:
    """Everything a search needs about one obligation, in float64 with exact-enclosure bounds."""

    def __init__(self, ob: Obligation, bound: Fraction | None = None):
        self.ob = ob
        self.variables = tuple(ob.variables)
        outs = [ob.goal] + [c.expr for c in ob.region]
        self.prog = compile_program(self.variables, outs, ob.functions)
        self.weights = {i: _layers_tensors(nd.data) for i, nd in enumerate(self.prog.nodes) if nd.op == "mlp"}
        root = [fraction_enclosure(Fraction(ob.box[v][0]))[0] for v in self.variables], \
               [fraction_enclosure(Fraction(ob.box[v][1]))[1] for v in self.variables]
        self.root_lo = torch.tensor(root[0], dtype=F64)
        self.root_hi = torch.tensor(root[1], dtype=F64)
        self.scale = torch.where(self.root_hi > self.root_lo, self.root_hi - self.root_lo, torch.ones_like(self.root_lo))
        # constraint bounds: a box misses [lo, hi] if its enclosure is below lo_dn or above hi_up
        inf = math.inf
        self.c_lo_dn = torch.tensor([fraction_enclosure(Fraction(c.lo))[0] if c.lo is not None else -inf
                                     for c in ob.region], dtype=F64)
        self.c_lo_up = torch.tensor([fraction_enclosure(Fraction(c.lo))[1] if c.lo is not None else -inf
                                     for c in ob.region], dtype=F64)
        self.c_hi_up = torch.tensor([fraction_enclosure(Fraction(c.hi))[1] if c.hi is not None else inf
                                     for c in ob.region], dtype=F64)
        self.c_hi_dn = torch.tensor([fraction_enclosure(Fraction(c.hi))[0] if c.hi is not None else inf
                                     for c in ob.region], dtype=F64)
        self.set_bound(ob.bound if bound is None else bound)

    def set_bound(self, bound: Fraction | None) -> None:
        self.bound = None if bound is None else Fraction(bound)
        if bound is None:
            self.bound_dn = self.bound_up = None
        else:
            self.bound_dn, self.bound_up = fraction_enclosure(Fraction(bound))

    @property
    def n(self) -> int:
        return len(self.variables)

    def enclose(self, lo: torch.Tensor, hi: torch.Tensor, refine_all: bool = False, want_grad: bool = False,
                skip_interval: bool = False):
        """(goal (lo, hi), [constraint (lo, hi)...], region_miss_code) for boxes [B, n].

        Interval pass for all boxes; the affine pass for those the interval pass did not close
        (``refine_all``: every box not dropped by the region, as sup needs tight upper bounds).
        ``want_grad`` adds a 4th value: the goal's affine slope per box (zeros where not refined),
        used only to pick candidate witness points. ``skip_interval``: affine pass only (cheaper
        when the interval filter closes nothing, as for small boxes). ``self.interval_closed``
        counts the boxes the interval pass alone closed (a hint for the search)."""
        if skip_interval:
            forms: list = []
            outs = _sanitized(affine.eval_affine(self.prog, self.weights, lo, hi, None, None, self.prog.outputs,
                                                 forms))
            miss = self._miss(outs[1:], lo.shape[0])
            self.interval_closed = None
            if want_grad:
                return outs[0], outs[1:], miss, forms[0].g
            return outs[0], outs[1:], miss
        vals, states = interval.eval_intervals(self.prog, self.weights, lo, hi)
        outs = _sanitized([vals[k] for k in self.prog.outputs])
        miss = self._miss(outs[1:], lo.shape[0])
        if refine_all or self.bound_dn is None:
            todo = miss == 0
        else:
            todo = (miss == 0) & ~(outs[0][1] <= self.bound_dn)
        idx = torch.nonzero(todo).squeeze(1)
        self.interval_closed = lo.shape[0] - idx.numel()
        slope = torch.zeros_like(lo)
        if idx.numel() == lo.shape[0]:    # every box refined: no sub-batch to gather and scatter
            forms: list = []
            outs = _sanitized(affine.eval_affine(self.prog, self.weights, lo, hi, vals, states,
                                                 self.prog.outputs, forms))
            slope = forms[0].g
            miss = self._miss(outs[1:], lo.shape[0])
        elif idx.numel():
            forms: list = []
            sub_vals = [None if v is None else (v[0][idx], v[1][idx]) for v in vals]
            sub_states = {k: _index_state(st, idx) for k, st in states.items()}
            refined = _sanitized(affine.eval_affine(self.prog, self.weights, lo[idx], hi[idx], sub_vals, sub_states,
                                                    self.prog.outputs, forms))
            slope = slope.index_copy(0, idx, forms[0].g)
            outs = [(o[0].index_copy(0, idx, r[0]), o[1].index_copy(0, idx, r[1])) for o, r in zip(outs, refined)]
            miss = self._miss(outs[1:], lo.shape[0])
        if want_grad:
            return outs[0], outs[1:], miss, slope
        return outs[0], outs[1:], miss

    def _miss(self, cons, batch: int) -> torch.Tensor:
        """0 if no constraint is proved violated on the box, else 1 + index of the first one."""
        code = torch.zeros(batch, dtype=torch.long)
        for k in range(len(cons) - 1, -1, -1):
            m = (cons[k][1] < self.c_lo_dn[k]) | (cons[k][0] > self.c_hi_up[k])
            code = torch.where(m, k + 1, code)
        return code

    def point_values(self, pts: torch.Tensor):
        """Outward-rounded goal enclosures at points and whether each point provably lies in the region."""
        vals, _ = interval.eval_intervals(self.prog, self.weights, pts, pts)
        outs = _sanitized([vals[k] for k in self.prog.outputs])
        goal = outs[0]
        feas = torch.ones(pts.shape[0], dtype=torch.bool)
        for k, (clo, chi) in enumerate(outs[1:]):
            feas &= (clo >= self.c_lo_up[k]) & (chi <= self.c_hi_dn[k])
        feas &= ((pts >= self.root_lo) & (pts <= self.root_hi)).all(1)
        return goal, feas

    def screen(self, pts: torch.Tensor):
        """Plain float64 goal values at points and whether each seems to lie in the region: an
        approximation for choosing which points to evaluate rigorously (never a bound)."""
        outs = point_estimates(self.prog, self.weights, pts)
        feas = ((pts >= self.root_lo) & (pts <= self.root_hi)).all(1)
        for k, v in enumerate(outs[1:]):
            feas &= (v >= self.c_lo_up[k]) & (v <= self.c_hi_dn[k])
        return torch.nan_to_num(outs[0], nan=-math.inf), feas

    def point_in_box_exactly(self, pt: list[float]) -> bool:
        return all(Fraction(self.ob.box[v][0]) <= Fraction(x) <= Fraction(self.ob.box[v][1])
                   for v, x in zip(self.variables, pt))

    def split(self, lo: torch.Tensor, hi: torch.Tensor):
        """Bisect each box at the midpoint of its longest edge normalised by the root box widths
        (first index on ties); the re-check replays exactly this rule."""
        d = torch.argmax((hi - lo) / self.scale, dim=1)
        rows = torch.arange(lo.shape[0])
        mid = (lo[rows, d] + hi[rows, d]) * 0.5
        lo2, hi2 = lo.clone(), hi.clone()
        hi1 = hi.clone()
        hi1[rows, d] = mid
        lo2[rows, d] = mid
        return torch.cat([lo, lo2]), torch.cat([hi1, hi2])


def _sanitized(enclosures: list) -> list:
    """The output enclosures that the tests compare, each guarded against NaN and inversion
    (cheap, and it keeps every test sound whatever an upstream operation returned)."""
    return [sanitize(lo, hi) for lo, hi in enclosures]


def _index_state(st: dict, idx):
    out = {}
    for key, v in st.items():
        if isinstance(v, list):
            out[key] = [None if x is None else (x[0][idx], x[1][idx]) for x in v]
        else:
            out[key] = (v[0][idx], v[1][idx])
    return out
