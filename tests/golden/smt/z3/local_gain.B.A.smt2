; cvnl obligation local_gain.B.A
; kind: local_gain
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
(declare-fun A.x () Real)
(declare-fun A.y () Real)
(assert (<= (- 1.0) B.z))
(assert (<= B.z 1.0))
(assert (<= (- 2.0) A.x))
(assert (<= A.x 2.0))
(assert (<= (- 2.0) A.y))
(assert (<= A.y 2.0))
(assert (<= (* 0.5 (* B.z B.z)) 0.3))
(assert (<= (+ (* 1.5 (* A.x A.x)) (* A.y A.y) (* A.x A.y)) 0.5))
(assert (> (+ (* 0.000625 (* A.x A.x)) (* 0.000625 (* B.z B.z))) 0.04))
(check-sat)
(exit)
