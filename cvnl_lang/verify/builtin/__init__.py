"""The built-in sound verifier: vectorised branch and bound with outward rounding.

Public API (the pipeline codes against exactly these names)::

    prove(ob, options=None) -> ProofResult            # for all x in region: goal <= bound
    sup(ob, tol, options=None) -> SupResult            # certified lower <= sup goal <= upper
    prove_many(obs, jobs, options=None), sup_many(obs, tol, jobs, options=None)   # process pool
    inf_level_violating(V, lie, variables, box, functions, c1, eps, tol)  # best band level
    min_on_box_boundary(V, variables, box, functions, tol)                 # sublevel set inside box
    min_value(V, variables, box, functions, tol)                           # sublevel set non-empty

Soundness argument
------------------
1. *Enclosures.* For a box B and program node f, the evaluators return [lo, hi] with
   f(B) within [lo, hi]. Interval arithmetic (``interval``) rounds every float operation outward
   by one ``nextafter`` step (IEEE operations are correctly rounded, so the exact result is within
   half an ulp) and pads library functions by 32 ulp relative + 2**-1000 absolute before the
   step. Constants enter as the float64 interval around the exact rational. NaN (0 * inf,
   inf - inf, domain errors) and any inverted enclosure (lo > hi) become [-inf, inf]
   (``rounding.sanitize``, also applied to every output enclosure before it is tested);
   periodic functions locate their poles and extrema m pi/2 against rigorous enclosures of
   m pi/2, so a float slip can only report a pole or an extremum that is not there;
   sqrt/log/1/x whose argument enclosure leaves the domain give [-inf, inf], so a partially
   undefined goal is never "proved".
2. *Affine forms* (``affine``) are first-order Taylor/mean-value models c + g.(x - m) +- r whose
   remainder r bounds every neglected term (products, curvature via derivative ranges over the
   node enclosure, rounding via gamma_n terms, see ``rounding``). The reported enclosure is the
   intersection with the interval one; both contain f(B), so the intersection does.
3. *Tests.* A leaf is closed when its goal enclosure's upper end is <= the largest float <= bound
   ("goal"), or when some constraint's enclosure lies strictly outside [lo_k, hi_k] widened to
   floats ("region": no point of the leaf is in the region). The leaves come from bisection of a
   root box containing the exact obligation box, so they cover it; thus every region point lies
   in a closed "goal" leaf and satisfies goal <= bound. PROVED is returned only when no open box
   remains -- never on timeout, budget or minimum width (those give UNKNOWN).
4. *Refutation.* A counterexample is a box centre whose point enclosure has goal_lo > the
   smallest float >= bound, whose constraint enclosures lie inside [lo_k, hi_k], and which lies
   in the exact (rational) box: so the exact goal there exceeds the bound at a region point.
   Before it is reported, the point is evaluated again in arb ball arithmetic (``confirm``, no
   code shared with the torch path); if that does not confirm the violation the answer is UNKNOWN.
5. *Optimisation.* ``sup``'s upper bound is the maximum of upper enclosures over all leaves not
   excluded by the region (plus a small slack), its lower bound the certified lower enclosure at
   a confirmed-feasible point (confirmed once more in ball arithmetic, whose lower bound there is
   taken when smaller; a witness it does not confirm is dropped). The certificate records the leaves with bound = upper, so
   ``cvnl_lang.verify.arb.recheck_certificate`` re-establishes the upper bound independently.
   Candidate witnesses are box centres and the box vertex the goal's linearisation points to;
   either way the value is re-evaluated at the point with outward rounding.
6. *Separable goals* (``separable``): c * prod_k phi_k(x_Gk) over a region whose constraints each
   involve one group: sup <= max over the vertices of the certified factor ranges [L_k, U_k]
   (the product is multilinear in the factor values), computed exactly in rationals; the
   certificate (``cvnl.product/1``) holds the factor certificates and is re-checked likewise.

Search order: ``prove`` is depth-first over batches of ``chunk`` boxes (memory stays bounded) and
probes the centres of the ``probes`` boxes with the largest upper bounds; ``sup`` is best-first
(largest upper bound first) -- the extreme-level helpers in ``levels`` are single ``sup`` calls,
not bisections over yes/no questions. Splits bisect the longest edge normalised by the root box.
Unsupported sympy constructs raise ``UnsupportedExpression`` (a ValueError) naming the node.
"""
from __future__ import annotations

from .extreme_levels import LevelResult, inf_level_violating, min_on_box_boundary, min_value
from .parallel import prove_many, sup_many
from .program import UnsupportedExpression
from .search import ProofResult, SupResult, VerifierOptions, prove, sup

__all__ = ["prove", "sup", "prove_many", "sup_many", "VerifierOptions", "ProofResult", "SupResult",
           "inf_level_violating", "min_on_box_boundary", "min_value", "LevelResult", "UnsupportedExpression"]
