; cvnl obligation box.B.quad.z.lo
; kind: box
; source: -
; compiler: cvnlc 0.1.0
; delta: 0.0001
; epsilon: -
; dialect: dreal
; claim: for all variables in the box satisfying the region, goal <= bound
; this file asserts the negation: unsat = proved
(set-logic QF_NRA)
(set-option :precision 0.0001)
(declare-fun B.z () Real)
(assert (<= (- 1.0) B.z))
(assert (<= B.z (- 1.0)))
(assert (> (- (* 0.5 (* B.z B.z))) (- 0.4501)))
(check-sat)
(exit)
