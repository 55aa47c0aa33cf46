; cvnl obligation box.B.quad.z.hi
; kind: box
; source: -
; compiler: cvnlc 0.1.0
; delta: 0.0001
; epsilon: -
; dialect: z3
; claim: for all variables in the box satisfying the region, goal <= bound
; this file asserts the negation: unsat = proved
(set-logic ALL)
(set-option :produce-models true)
(declare-fun B.z () Real)
(assert (<= 1.0 B.z))
(assert (<= B.z 1.0))
(assert (> (- (* 0.5 (* B.z B.z))) (- 0.4501)))
(check-sat)
(exit)
