; cvnl obligation quad_roa.A
; kind: quad_roa
; source: -
; compiler: cvnlc 0.1.0
; delta: 0.0001
; epsilon: 0.0001
; dialect: z3
; claim: for all variables in the box satisfying the region, goal <= bound
; this file asserts the negation: unsat = proved
(set-logic ALL)
(set-option :produce-models true)
(declare-fun A.x () Real)
(declare-fun A.y () Real)
(assert (<= (- 2.0) A.x))
(assert (<= A.x 2.0))
(assert (<= (- 2.0) A.y))
(assert (<= A.y 2.0))
(assert (<= 0.5 (+ (* 1.5 (* A.x A.x)) (* A.y A.y) (* A.x A.y))))
(assert (<= (+ (* 1.5 (* A.x A.x)) (* A.y A.y) (* A.x A.y)) 2.0))
(assert (> (+ (* A.y (+ (* 3.0 A.x) A.y)) (* (+ (- A.x) (- A.y)) (+ A.x (* 2.0 A.y)))) (- 0.0001)))
(check-sat)
(exit)
