"""Branch and bound over box batches: ``prove`` (depth-first) and ``sup`` (best-first)."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from fractions import Fraction

import torch

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.bnb_format import leaf_count
from cvnl_lang.verify.contract import Status

from .leaf_certificate import make_certificate
from .confirm import confirmed_witness, confirms_violation
from .evaluator import Evaluator
from .malloc import keep_freed_memory


# candidate witnesses per sup batch evaluated rigorously, after a plain-float screen of all of them
WITNESS_PICKS = 64
# A batch has a fixed cost however small (hundreds of torch calls), large next to its cost per box:
# while few boxes are left to split, each is bisected repeatedly (the same rule, so the leaves are
# still those of repeated bisection) until the batch has about this many boxes. The few extra
# leaves this makes cost less than the many small batches it saves.
MIN_BATCH = 1024
MAX_SPLIT_DEPTH = 4


def _split_to_batch(ev: Evaluator, lo: torch.Tensor, hi: torch.Tensor):
    lo, hi = ev.split(lo, hi)
    for _ in range(MAX_SPLIT_DEPTH - 1):
        if lo.shape[0] * 2 > MIN_BATCH:
            break
        lo, hi = ev.split(lo, hi)
    return lo, hi


@dataclass
class VerifierOptions:
    max_boxes: int = 2_000_000      # boxes evaluated in total
    min_width: float = 1e-9          # a box narrower than this on every edge is not split
    time_limit_s: float = 60.0
    chunk: int = 8192                # boxes per torch batch
    threads: int = 1                 # torch.set_num_threads; one: on these batch sizes more threads cost
                                     # more than they save (parallel work goes to worker processes)
    certificate: bool = True         # collect the leaf boxes
    probes: int = 256                # box centres tried as counterexamples per batch (prove)
    separable: bool = True           # split product goals over independent variable groups (>= 3 vars)


@dataclass
class ProofResult:
    """The built-in verifier's decision of a claim (the pipeline receives it as a
    ``contract.ProofResult`` from ``verifiers.builtin``)."""

    status: Status                                 # PROVED | REFUTED | UNKNOWN
    counterexample: dict[str, float] | None = None
    leaves: int = 0
    boxes_processed: int = 0
    time_s: float = 0.0
    certificate: dict | None = None
    reason: str | None = None
    counterexample_value: float | None = None      # a certified lower bound of the goal there

    def __post_init__(self):
        self.status = Status(self.status)


@dataclass
class SupResult:
    """The built-in verifier's bounds of a sup (the pipeline receives them as a
    ``contract.SupResult`` from ``verifiers.builtin``)."""

    lower: float                                   # from a feasible witness; -inf if none
    upper: float                                   # sound: sup <= upper
    empty: bool = False
    witness: dict[str, float] | None = None
    certificate: dict | None = None
    boxes_processed: int = 0
    time_s: float = 0.0
    converged: bool = False
    reason: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def leaves(self) -> int:
        """Leaf boxes in the certificate (0 without one; product certificates count their factors')."""
        c = self.certificate or {}
        if "leaves" in c:
            return leaf_count(c)
        return sum(leaf_count(f.get(k) or {}) for f in c.get("factors", [])
                   for k in ("sup_certificate", "inf_certificate"))


def _setup(options: VerifierOptions | None) -> VerifierOptions:
    options = options or VerifierOptions()
    torch.set_num_threads(max(1, options.threads))
    keep_freed_memory()
    return options


def _point_dict(ev: Evaluator, pt) -> dict[str, float]:
    return {str(v): float(x) for v, x in zip(ev.variables, pt)}


def prove(ob: Obligation, options: VerifierOptions | None = None) -> ProofResult:
    """Decide ``for all x in region: goal <= bound``. PROVED only when every leaf box is closed by a
    rigorous test; REFUTED only with a point whose outward-rounded evaluation confirms the violation."""
    if ob.bound is None:
        raise ValueError(f"obligation {ob.id} is a query (bound None): use sup()")
    opt = _setup(options)
    t0 = time.perf_counter()
    split = _split_for(ob, opt)
    if split is not None:
        return _prove_separable(ob, split, opt, t0)
    ev = Evaluator(ob)
    return prove_with(ev, opt, t0)


def _split_for(ob: Obligation, opt: VerifierOptions):
    if not opt.separable or len(ob.variables) < 3:
        return None
    from .separable import detect
    return detect(ob)


def _prove_separable(ob: Obligation, split, opt: VerifierOptions, t0: float) -> ProofResult:
    """Decide goal <= bound from certified bounds of the separable sup, tightening the tolerance."""
    from .separable import sup_separable
    bound = Fraction(ob.bound)
    tol = 1e-2 * max(1.0, abs(float(bound)))
    processed = 0
    while True:
        s = sup_separable(ob, split, tol, opt, _sup_generic, t0)
        processed += s.boxes_processed
        done = dict(boxes_processed=processed, time_s=time.perf_counter() - t0)
        if s.empty or (math.isfinite(s.upper) and Fraction(s.upper) <= bound):
            cert = s.certificate
            if cert is not None and not s.empty:
                cert = dict(cert, bound=f"{bound.numerator}/{bound.denominator}")
            return ProofResult("PROVED", leaves=s.leaves, certificate=cert if opt.certificate else None, **done)
        # sup_separable's lower bound at its witness is confirmed by ball arithmetic already
        if s.witness is not None and math.isfinite(s.lower) and Fraction(s.lower) > bound:
            return ProofResult("REFUTED", counterexample=s.witness, counterexample_value=s.lower, **done)
        if time.perf_counter() - t0 > opt.time_limit_s or processed >= opt.max_boxes or tol < 1e-12:
            return ProofResult("UNKNOWN", reason="separable bounds did not decide the claim within the budget", **done)
        tol /= 100.0


def _few_pending(stack: list, lo: torch.Tensor) -> bool:
    """Few boxes left to process: the next batch would be mostly fixed cost."""
    return sum(x.shape[0] for x in stack) + 2 * lo.shape[0] < MIN_BATCH


def prove_with(ev: Evaluator, opt: VerifierOptions, t0: float) -> ProofResult:
    stack_lo, stack_hi = [ev.root_lo[None]], [ev.root_hi[None]]
    pending = 1
    leaf_lo, leaf_hi, leaf_test = [], [], []
    processed = 0
    skip_iv = False      # skip the interval filter while it closes (almost) nothing

    def result(status, **kw):
        leaves = sum(x.shape[0] for x in leaf_lo)
        cert = None
        if status == "PROVED" and opt.certificate:
            cert = make_certificate(ev, torch.cat(leaf_lo), torch.cat(leaf_hi), torch.cat(leaf_test), ev.bound)
        return ProofResult(status, leaves=leaves, boxes_processed=processed, time_s=time.perf_counter() - t0,
                           certificate=cert, **kw)

    while pending:
        if processed >= opt.max_boxes:
            return result("UNKNOWN", reason=f"box budget {opt.max_boxes} exhausted")
        if time.perf_counter() - t0 > opt.time_limit_s:
            return result("UNKNOWN", reason=f"time limit {opt.time_limit_s} s reached")
        lo, hi = torch.cat(stack_lo), torch.cat(stack_hi)
        take = min(opt.chunk, lo.shape[0])
        stack_lo, stack_hi = [lo[:-take]] if take < lo.shape[0] else [], [hi[:-take]] if take < lo.shape[0] else []
        lo, hi = lo[-take:], hi[-take:]
        processed += take
        goal, _cons, miss = ev.enclose(lo, hi, skip_interval=skip_iv)
        if ev.interval_closed is not None:
            skip_iv = ev.interval_closed < 0.02 * take and take >= 256
        else:
            skip_iv = (processed // take) % 8 != 0    # re-test the filter's usefulness now and then
        closed_goal = goal[1] <= ev.bound_dn
        closed = closed_goal | (miss > 0)
        if closed.any():
            leaf_lo.append(lo[closed]), leaf_hi.append(hi[closed])
            leaf_test.append(torch.where(closed_goal[closed], 0, miss[closed]))
        lo, hi = lo[~closed], hi[~closed]
        if lo.shape[0]:
            # try the centres of the boxes most likely to hold a violation (largest upper bound)
            ghi = goal[1][~closed]
            probe = torch.topk(torch.nan_to_num(ghi, nan=float("inf")), min(opt.probes, ghi.shape[0])).indices
            centres = ((lo + hi) * 0.5)[probe]
            gv, feas = ev.point_values(centres)
            bad = feas & (gv[0] > ev.bound_up)
            if bad.any():
                k = int(torch.nonzero(bad)[0])
                pt = centres[k].tolist()
                if ev.point_in_box_exactly(pt):
                    if not confirms_violation(ev.ob, pt, ev.bound):
                        return result("UNKNOWN", reason=f"the violation found at {_point_dict(ev, pt)} is not "
                                                        "confirmed by ball arithmetic")
                    return result("REFUTED", counterexample=_point_dict(ev, pt),
                                  counterexample_value=float(gv[0][k]))
            if ((hi - lo) < opt.min_width).all(1).any():
                return result("UNKNOWN", reason=f"minimum box width {opt.min_width} reached undecided")
            lo, hi = _split_to_batch(ev, lo, hi) if _few_pending(stack_lo, lo) else ev.split(lo, hi)
            stack_lo.append(lo), stack_hi.append(hi)
        pending = sum(x.shape[0] for x in stack_lo)
    return result("PROVED")


def sup(ob: Obligation, tol: float, options: VerifierOptions | None = None) -> SupResult:
    """Certified bounds lower <= sup_{region} goal <= upper by best-first branch and bound."""
    opt = _setup(options)
    t0 = time.perf_counter()
    split = _split_for(ob, opt)
    if split is not None:
        from .separable import sup_separable
        return sup_separable(ob, split, tol, opt, _sup_generic, t0)
    return _sup_generic(ob, tol, opt, t0)


def _sup_generic(ob: Obligation, tol: float, opt: VerifierOptions, t0: float | None = None) -> SupResult:
    t0 = time.perf_counter() if t0 is None else t0
    ev = Evaluator(ob, bound=None)
    return sup_with(ev, tol, opt, t0)


def sup_with(ev: Evaluator, tol: float, opt: VerifierOptions, t0: float) -> SupResult:
    # head-room so an independent re-check of ub <= upper is not razor-thin (none for tol = inf)
    slack = tol / 8.0 if math.isfinite(tol) else 0.0
    q_lo, q_hi = ev.root_lo[None], ev.root_hi[None]
    goal, _c, miss = ev.enclose(q_lo, q_hi, refine_all=True)
    leaf_lo, leaf_hi, leaf_test = [], [], []
    if miss[0] > 0:
        leaf_lo, leaf_hi, leaf_test = [q_lo], [q_hi], [miss]
        q_lo, q_hi, q_ub = q_lo[:0], q_hi[:0], goal[1][:0]
    else:
        q_ub = goal[1]
    lower, witness, pruned_max = -math.inf, None, -math.inf
    processed, reason, converged = 1, None, False
    batches = 0
    while True:
        upper_now = max(float(q_ub.max()) if q_ub.numel() else -math.inf, pruned_max)
        if q_ub.numel() == 0 or upper_now + slack - lower <= tol:
            converged = True
            break
        if processed >= opt.max_boxes:
            reason = f"box budget {opt.max_boxes} exhausted"
            break
        if time.perf_counter() - t0 > opt.time_limit_s:
            reason = f"time limit {opt.time_limit_s} s reached"
            break
        splittable = ~((q_hi - q_lo) < opt.min_width).all(1)
        if not splittable.any():
            reason = f"minimum box width {opt.min_width} reached"
            break
        score = torch.where(splittable, q_ub, -math.inf)
        take = min(opt.chunk // 2, int(splittable.sum()))
        top = torch.topk(score, take).indices
        keep = torch.ones(q_ub.shape[0], dtype=torch.bool)
        keep[top] = False
        lo, hi = _split_to_batch(ev, q_lo[top], q_hi[top])
        q_lo, q_hi, q_ub = q_lo[keep], q_hi[keep], q_ub[keep]
        processed += lo.shape[0]
        # the interval intersection matters for big boxes; once boxes are small, every 4th batch
        # keeps it (so it is re-tested) and the others use the affine pass alone
        batches += 1
        small = bool((((hi - lo) / ev.scale).max(1).values < 1e-2).all())
        goal, _c, miss, slope = ev.enclose(lo, hi, refine_all=True, want_grad=True,
                                           skip_interval=small and batches % 4 != 0)
        # candidate witnesses: box centres and the vertex the goal's linearisation points to
        centres = torch.cat([(lo + hi) * 0.5, torch.where(slope > 0, hi, torch.where(slope < 0, lo, (lo + hi) * 0.5))])
        # screened in plain floats; only the most promising few are evaluated rigorously
        approx, seems = ev.screen(centres)
        pick = torch.topk(torch.where(seems, approx, -math.inf), min(WITNESS_PICKS, centres.shape[0])).indices
        centres = centres[pick]
        gv, feas = ev.point_values(centres)
        cand = torch.where(feas, gv[0], -math.inf)
        if cand.numel() and float(cand.max()) > lower:
            k = int(torch.argmax(cand))
            pt = centres[k].tolist()
            if ev.point_in_box_exactly(pt):
                lower, witness = float(cand[k]), _point_dict(ev, pt)
        region_leaf = miss > 0
        if region_leaf.any():
            leaf_lo.append(lo[region_leaf]), leaf_hi.append(hi[region_leaf]), leaf_test.append(miss[region_leaf])
        prune = ~region_leaf & (goal[1] <= lower)
        if prune.any():
            leaf_lo.append(lo[prune]), leaf_hi.append(hi[prune])
            leaf_test.append(torch.zeros(int(prune.sum()), dtype=torch.long))
            pruned_max = max(pruned_max, float(goal[1][prune].max()))
        live = ~region_leaf & ~prune
        q_lo, q_hi, q_ub = torch.cat([q_lo, lo[live]]), torch.cat([q_hi, hi[live]]), torch.cat([q_ub, goal[1][live]])
    upper = max(float(q_ub.max()) if q_ub.numel() else -math.inf, pruned_max)
    if witness is not None:
        lower, witness = confirmed_witness(ev.ob, witness, lower)
        if converged and not (q_ub.numel() == 0 or upper + slack - lower <= tol):
            converged, reason = False, "the witness's value is not confirmed by ball arithmetic"
    empty = upper == -math.inf and witness is None
    if not empty:
        upper = math.nextafter(upper + slack, math.inf) if math.isfinite(upper) else upper
    cert = None
    if opt.certificate and not math.isnan(upper) and upper != math.inf:
        all_lo = torch.cat(leaf_lo + [q_lo]) if leaf_lo or q_lo.numel() else q_lo
        all_hi = torch.cat(leaf_hi + [q_hi]) if leaf_hi or q_hi.numel() else q_hi
        all_t = torch.cat(leaf_test + [torch.zeros(q_lo.shape[0], dtype=torch.long)])
        bound = None if empty else Fraction(upper)
        cert = make_certificate(ev, all_lo, all_hi, all_t, bound)
    return SupResult(lower=lower, upper=upper, empty=empty, witness=witness, certificate=cert,
                     boxes_processed=processed, time_s=time.perf_counter() - t0, converged=converged,
                     reason=reason)
