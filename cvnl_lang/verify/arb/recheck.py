"""Independent re-check of a ``cvnl.bnb`` certificate with arb ball arithmetic.

Checks, sharing no evaluation code with the torch verifier:
  1. the certificate belongs to the obligation (id, variable order) and its root box contains the
     obligation's exact box (rational comparison);
  2. the leaves are exactly the leaves of a bisection tree of the root under the documented split
     rule (replayed here from the root; a missing or extra leaf fails);
  3. every leaf passes its test in ball arithmetic: "goal" (test 0): the goal's enclosure is
     <= bound (the certificate's exact rational, which must not exceed the obligation's bound
     when the obligation has one); "region" (test k >= 1): constraint k-1's enclosure misses
     [lo, hi]. Leaves are tested in batches first (``leafbatch``: affine forms of many leaves at
     once, a few bisections of a leaf they cannot close); a leaf still open is tested by the
     scalar evaluator (``evaluate``), bisected if need be (LEAF_SPLIT_BUDGET boxes at most). A
     leaf passes when every piece of it passes the same test, shown either way.
Product certificates (separable goals) are dispatched to ``product.recheck_product``.

``recheck_certificates`` re-checks many certificates (a run's answers) at once: with ``jobs`` > 1
one pool of worker processes takes every certificate's cover replay and its leaves in chunks; each
certificate's verdict and failures are those of the one-process check, in the same order.
"""
from __future__ import annotations

from fractions import Fraction

import flint
import numpy as np

from cvnl_lang.compiler.obligation import Obligation
from cvnl_lang.verify.bnb_format import READABLE_FORMATS, leaf_boxes, leaf_count, leaf_tests

from .evaluate import PREC, BoxEvaluator, _q
from .leafbatch import closed_leaves
from .network import NetworkError
from .serialize import parse_frac

MAX_DEPTH = 400


def _cover(root_lo, root_hi, leaves: dict) -> tuple[bool, str]:
    scale = [(h - l) if h > l else 1.0 for l, h in zip(root_lo, root_hi)]
    used = splits = 0
    stack = [(tuple(root_lo), tuple(root_hi), 0)]
    while stack:
        lo, hi, depth = stack.pop()
        key = tuple(x for pair in zip(lo, hi) for x in pair)
        if key in leaves:
            used += 1
            continue
        splits += 1
        if splits > len(leaves):   # a bisection tree with L leaves has L - 1 internal boxes
            return False, "the leaves do not form a bisection tree of the root box"
        if depth > MAX_DEPTH:
            return False, f"box {key} is neither a leaf nor split within depth {MAX_DEPTH}"
        widths = [(h - l) / s for l, h, s in zip(lo, hi, scale)]
        d = max(range(len(widths)), key=lambda k: widths[k])
        mid = (lo[d] + hi[d]) * 0.5
        if not lo[d] < mid < hi[d]:
            return False, f"box {key} cannot be split and is not a leaf"
        hi1 = list(hi); hi1[d] = mid
        lo2 = list(lo); lo2[d] = mid
        stack.append((tuple(lo2), tuple(hi), depth + 1))
        stack.append((tuple(lo), tuple(hi1), depth + 1))
    if used != len(leaves):
        return False, f"{len(leaves) - used} leaves are not part of the bisection tree"
    return True, "leaves partition the root box"


# A leaf the verifier closed may need a little more room in ball arithmetic (arb's enclosures are
# not the torch path's, and some are looser): such a leaf is then checked as a union of sub-boxes
# (bisected here, up to this many evaluations per leaf). Every sub-box must pass the leaf's own
# test, so the claim re-checked is exactly the certificate's; only the work to show it grows.
LEAF_SPLIT_BUDGET = 256


# A leaf that fails at the working precision is tried again at these before it is rejected: a
# claim true by less than the working precision's resolution (sin x <= 1 + 1e-17) needs midpoints,
# and the bound's own ball, at higher precision. A leaf passes at any of them or fails.
RETRY_PRECISIONS = (4 * PREC, 16 * PREC)


def _test_box(ob, lo, hi, t, bound, prec) -> bool:
    ev = BoxEvaluator(ob.variables, lo, hi, ob.functions, prec)
    if t == 0:
        if bound is None:
            return False
        X, _ = ev.eval(ob.goal)
        return X.is_finite() and bool(X <= _q(bound))
    if 1 <= t <= len(ob.region):
        c = ob.region[t - 1]
        X, _ = ev.eval(c.expr)
        return X.is_finite() and ((c.lo is not None and bool(X < _q(Fraction(c.lo)))) or
                                  (c.hi is not None and bool(X > _q(Fraction(c.hi)))))
    return False


def _read_by_test(ob, t) -> list[int]:
    """Positions of the variables test ``t``'s expression reads (all of them for a network term,
    whose inputs are not free symbols): only these are worth splitting."""
    expr = ob.goal if t == 0 else ob.region[t - 1].expr
    if ob.functions:
        return list(range(len(ob.variables)))
    free = expr.free_symbols
    read = [k for k, v in enumerate(ob.variables) if v in free]
    return read or list(range(len(ob.variables)))


def _leaf_passes(ob, lo, hi, t, bound: Fraction | None) -> bool:
    """The leaf's test holds on the whole leaf, at the working precision or a higher one."""
    return any(_leaf_passes_at(ob, lo, hi, t, bound, prec) for prec in (PREC,) + RETRY_PRECISIONS)


def _leaf_passes_at(ob, lo, hi, t, bound: Fraction | None, prec: int) -> bool:
    """The leaf's test holds on the whole leaf, shown directly or on a bisection of it. The
    bisection splits only the variables the test reads: a claim tight along one variable (sin x
    <= 1 + 1e-17) needs narrow boxes in that variable alone."""
    if not 0 <= t <= len(ob.region) or (t == 0 and bound is None):
        return False
    split_over = _read_by_test(ob, t)
    stack, spent = [(list(lo), list(hi))], 0
    while stack:
        a, b = stack.pop()
        spent += 1
        if spent > LEAF_SPLIT_BUDGET:
            return False
        if _test_box(ob, a, b, t, bound, prec):
            continue
        d = max(split_over, key=lambda k: b[k] - a[k])
        mid = (a[d] + b[d]) * 0.5
        if not a[d] < mid < b[d]:
            return False
        b1, a2 = list(b), list(a)
        b1[d], a2[d] = mid, mid
        stack += [(a2, b), (a, b1)]
    return True


def _check_leaves(args) -> tuple[list[str], int]:
    """(failures, leaves the batch test could not close) among (leaf box, test) items; run in
    worker processes when ``jobs`` > 1. Leaves are tested in batches first (``leafbatch``); one
    left open there gets the scalar evaluator (``_leaf_passes``), whose enclosures also meet
    interval bounds: a leaf passes when either shows its test on it."""
    ob, items, bound, max_failures = args
    fail: list[str] = []
    scalar = 0
    by_test: dict[int, list] = {}
    for box, t in items:
        by_test.setdefault(t, []).append(box)
    try:
        for t, boxes in sorted(by_test.items()):
            arr = np.asarray(boxes, dtype=np.float64).reshape(len(boxes), 2 * len(ob.variables))
            try:
                closed = closed_leaves(ob, arr, t, bound)
            except NetworkError as e:   # a network term without meaning: no leaf of this test passes
                fail.append(f"test {t} cannot be evaluated: {e}")
                if len(fail) >= max_failures:
                    return fail, scalar
                continue
            except ValueError:          # an expression the batch cannot take: the scalar evaluator decides
                closed = np.zeros(len(boxes), dtype=bool)
            for box, ok in zip(boxes, closed):
                if ok:
                    continue
                scalar += 1
                if not _leaf_passes(ob, list(box[0::2]), list(box[1::2]), t, bound):
                    fail.append(f"leaf {list(box)} fails its test {t}")
                    if len(fail) >= max_failures:
                        return fail, scalar
    finally:
        flint.ctx.prec = 53
    return fail, scalar


def recheck_certificate(ob: Obligation, certificate: dict, max_failures: int = 5, jobs: int = 1) -> tuple[bool, dict]:
    """Re-check ``certificate`` for ``ob``. Returns (ok, details) with details["failures"] listing problems.

    ``jobs`` > 1 spreads the leaf checks over worker processes."""
    return next(recheck_certificates([(ob, certificate)], max_failures, jobs))


# How a re-check spreads over ``jobs`` worker processes: one pool for every certificate of the
# re-check (a run's answers are many, most of them small, and a few hold most of the leaves), fed
# with each certificate's cover replay and its leaves in chunks. A chunk is a contiguous run of the
# certificate's leaves in the order the one-process check takes them (by test, then as listed), so
# the failures gathered chunk by chunk, in chunk order, are the one-process check's, in its order.
# A re-check of at most IN_PROCESS_LEAVES leaves in all stays in this process (a pool would cost more).
IN_PROCESS_LEAVES = 64
CHUNKS_PER_JOB = 8      # per certificate: enough chunks for the workers to even out their loads
MIN_CHUNK, MAX_CHUNK = 64, 1024   # leaves; a chunk pays one pickled obligation and one compiled program per test
_MALFORMED = (KeyError, TypeError, ValueError, IndexError)


def recheck_certificates(pairs, max_failures: int = 5, jobs: int = 1):
    """Re-check each (obligation, certificate) of ``pairs``; yields (ok, details) for each, in the
    order of ``pairs`` (each as ``recheck_certificate`` gives it, whatever ``jobs``), as soon as it
    and those before it are done. ``jobs`` > 1: the cover replays and leaf chunks of all of them
    go to one pool of worker processes."""
    pairs = list(pairs)
    if len(pairs) == 1 and _is_product(pairs[0][1]):   # alone: its factors' certificates get the workers
        plan = _plan(*pairs[0])
        if plan.product:
            yield _product_task((plan.ob, plan.certificate, max_failures, jobs))
            return
    if jobs <= 1 or _work(pairs) <= IN_PROCESS_LEAVES:
        for ob, certificate in pairs:
            plan = _plan(ob, certificate)
            yield _finish(plan, _run_here(plan, max_failures), max_failures)
        return
    from cvnl_lang.process_pool import guarded_pool, killed_on_interrupt
    with killed_on_interrupt(guarded_pool(jobs)) as pool:
        submitted = []
        for ob, certificate in pairs:   # the workers start on a certificate while the next is read here
            plan = _plan(ob, certificate)
            submitted.append((plan, _submit(pool, plan, max_failures, jobs)))
        for plan, futures in submitted:
            yield _finish(plan, futures, max_failures)


def _is_product(certificate) -> bool:
    return isinstance(certificate, dict) and certificate.get("format") == "cvnl.product/1"


def _work(pairs) -> int:
    """About how many leaves the pairs hold (a product certificate counts as more than stay here)."""
    total = 0
    for _, certificate in pairs:
        if _is_product(certificate):
            total += IN_PROCESS_LEAVES + 1
        elif isinstance(certificate, dict):
            try:
                total += leaf_count(certificate)
            except (KeyError, TypeError, ValueError, IndexError):
                pass   # malformed: _plan says so
    return total


class _Plan:
    """A certificate after the checks that need no leaf evaluation: its details (with the failures
    found so far), and the leaf work left: its cover replay and its (leaf box, test) items, sorted
    by test as ``_check_leaves`` takes them; a product certificate is re-checked as one task."""

    def __init__(self, ob, certificate, details):
        self.ob, self.certificate, self.details = ob, certificate, details
        self.items: list = []
        self.bound = None
        self.root = None        # (lo, hi) floats of the root box: the cover replay is still to do
        self.leaves: dict = {}
        self.product = False
        self.error = None       # a malformed certificate's failure, after those found before it


def _plan(ob, certificate) -> _Plan:
    details: dict = {"obligation": ob.id, "leaves": 0, "failures": []}
    plan = _Plan(ob, certificate, details)
    fail = details["failures"]
    try:
        names = [str(v) for v in ob.variables]
        if certificate.get("format") == "cvnl.product/1":
            if certificate.get("obligation") != ob.id:
                fail.append("certificate does not belong to this obligation")
            else:
                plan.product = True
            return plan
        if certificate.get("format") not in READABLE_FORMATS:
            fail.append("unknown certificate format")
            return plan
        if certificate.get("obligation") != ob.id or certificate.get("variables") != names:
            fail.append("certificate does not belong to this obligation")
            return plan
        root = certificate["root"]
        if not isinstance(root, list) or len(root) != len(names):
            fail.append("the root box does not have one interval per variable")
            return plan
        for v, (rlo, rhi) in zip(ob.variables, root):
            blo, bhi = ob.box[v]
            if not (Fraction(rlo) <= Fraction(blo) and Fraction(bhi) <= Fraction(rhi)):
                fail.append(f"root box does not contain the box of {v}")
        bound = parse_frac(certificate.get("bound"))
        if ob.bound is not None and bound is not None and bound > Fraction(ob.bound):
            fail.append("certificate bound exceeds the obligation's bound")
        leaf_array, test_array = leaf_boxes(certificate), leaf_tests(certificate)
        if leaf_array.size == 0:  # a format-1 empty list has no second axis
            leaf_array = leaf_array.reshape(0, 2 * len(names))
        if leaf_array.ndim != 2 or leaf_array.shape[1] != 2 * len(names) or test_array.ndim != 1:
            fail.append("leaves or tests have the wrong shape")
            return plan
        if leaf_array.shape[0] != test_array.shape[0]:
            fail.append("leaves and tests differ in length")
            return plan
        leaves_raw, tests = leaf_array.tolist(), test_array.tolist()
        leaves = {tuple(float(x) for x in box): int(t) for box, t in zip(leaves_raw, tests)}
        if len(leaves) != len(leaves_raw):
            fail.append("duplicate leaves")
        plan.root = ([float(a) for a, _ in root], [float(b) for _, b in root])
        plan.leaves, plan.bound = leaves, bound
        # by test, stably: the order in which _check_leaves takes the leaves of one list
        plan.items = sorted(leaves.items(), key=lambda item: item[1])
        details["leaves"] = len(plan.items)
        details["leaves_scalar"] = 0
    except _MALFORMED as e:
        plan.error = f"malformed certificate: {type(e).__name__}: {e}"
    return plan


def _chunks(plan: _Plan, jobs: int) -> list[list]:
    n = len(plan.items)
    size = min(MAX_CHUNK, max(MIN_CHUNK, -(-n // (jobs * CHUNKS_PER_JOB))))
    return [plan.items[i:i + size] for i in range(0, n, size)]


class _Here:
    """A task run in this process when its result is asked for (a future's result and cancel)."""

    def __init__(self, fn, args):
        self.fn, self.args = fn, args

    def result(self):
        return self.fn(self.args)

    def cancel(self) -> bool:
        return True


def _run_here(plan: _Plan, max_failures: int) -> list:
    """The plan's remaining work in this process, as the worker tasks would do it: all its leaves
    in one chunk."""
    if plan.product:
        return [_Here(_product_task, (plan.ob, plan.certificate, max_failures, 1))]
    if plan.error is not None or plan.root is None:
        return []
    return [_Here(_cover_task, (plan.root, plan.leaves)),
            _Here(_leaves_task, (plan.ob, plan.items, plan.bound, max_failures))]


def _submit(pool, plan: _Plan, max_failures: int, jobs: int) -> list:
    if plan.product:
        return [pool.submit(_product_task, (plan.ob, plan.certificate, max_failures, 1))]
    if plan.error is not None or plan.root is None:
        return []
    return ([pool.submit(_cover_task, (plan.root, plan.leaves))] +
            [pool.submit(_leaves_task, (plan.ob, chunk, plan.bound, max_failures)) for chunk in _chunks(plan, jobs)])


def _product_task(args) -> tuple[bool, dict]:
    """A product certificate's re-check (``product.recheck_product``), its factors' certificates
    re-checked with ``jobs`` workers (1 in a worker process)."""
    from .product import recheck_product
    ob, certificate, max_failures, jobs = args
    try:
        return recheck_product(ob, certificate, lambda o, c: recheck_certificate(o, c, max_failures, jobs))
    except _MALFORMED as e:
        return False, {"obligation": ob.id, "leaves": 0, "failures": [f"malformed certificate: {type(e).__name__}: {e}"]}
    finally:
        flint.ctx.prec = 53


def _cover_task(args) -> tuple[bool, str]:
    root, leaves = args
    try:
        return _cover(root[0], root[1], leaves)
    except _MALFORMED as e:
        return False, f"malformed certificate: {type(e).__name__}: {e}"


def _leaves_task(args) -> tuple[list[str], int, str | None]:
    """``_check_leaves`` on one chunk: (failures, leaves the batch left to the scalar evaluator,
    the malformed certificate's failure or None)."""
    try:
        fail, scalar = _check_leaves(args)
        return fail, scalar, None
    except _MALFORMED as e:
        return [], 0, f"malformed certificate: {type(e).__name__}: {e}"
    finally:
        flint.ctx.prec = 53


def _finish(plan: _Plan, tasks: list, max_failures: int) -> tuple[bool, dict]:
    """(ok, details) of a plan from its tasks (futures, or ``_Here``), in the order they were made:
    the cover replay, then the leaf chunks. Failures are merged in chunk order (the one-process
    order; a test that cannot be evaluated is named once); at ``max_failures`` the chunks not yet
    started are cancelled, as the one-process check stops there."""
    details, fail = plan.details, plan.details["failures"]
    if plan.product:
        return tasks[0].result()
    if plan.error is not None:
        fail.append(plan.error)
        return False, details
    if plan.root is None:
        return (not fail), details
    ok_cover, msg = tasks[0].result()
    details["cover"] = msg
    if not ok_cover:
        fail.append(msg)
    leaf_fail: list[str] = []
    chunks = tasks[1:]
    for i, task in enumerate(chunks):
        if len(leaf_fail) >= max_failures:
            for rest in chunks[i:]:
                rest.cancel()
            break
        part, scalar, error = task.result()
        if error is not None:
            for rest in chunks[i + 1:]:
                rest.cancel()
            fail.append(error)
            return False, details
        details["leaves_scalar"] += scalar
        leaf_fail += [m for m in part if m not in leaf_fail]
    fail.extend(leaf_fail[:max_failures])
    return (not fail), details
