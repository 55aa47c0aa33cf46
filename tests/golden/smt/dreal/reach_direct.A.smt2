; cvnl obligation reach_direct.A
; kind: reach_direct
; source: -
; compiler: cvnlc 0.1.0
; delta: 0.0001
; epsilon: 0.0001
; dialect: dreal
; claim: for all variables in the box satisfying the region, goal <= bound
; this file asserts the negation: unsat = proved
(set-logic QF_NRA)
(set-option :precision 0.0001)
(declare-fun A.x () Real)
(declare-fun A.y () Real)
(declare-fun B.z () Real)
; neural function V_A: 2 inputs, hidden widths [3], activation tanh
(define-fun V_A.h1_0 ((in0 Real) (in1 Real)) Real (tanh (+ (* 0.5 in0) (* (- 0.25) in1))))
(define-fun V_A.h1_1 ((in0 Real) (in1 Real)) Real (tanh (+ 0.1000000000000000055511151231257827021181583404541015625 (* 0.1000000000000000055511151231257827021181583404541015625 in0) (* 0.75 in1))))
(define-fun V_A.h1_2 ((in0 Real) (in1 Real)) Real (tanh (+ (- 0.200000000000000011102230246251565404236316680908203125) (* (- 1.0) in0) (* 0.299999999999999988897769753748434595763683319091796875 in1))))
(define-fun V_A ((in0 Real) (in1 Real)) Real (+ 0.05000000000000000277555756156289135105907917022705078125 (V_A.h1_0 in0 in1) (* (- 0.5) (V_A.h1_1 in0 in1)) (* 0.25 (V_A.h1_2 in0 in1))))
(define-fun V_A.d1_0_0 ((in0 Real) (in1 Real)) Real (* (- 1.0 (* (V_A.h1_0 in0 in1) (V_A.h1_0 in0 in1))) 0.5))
(define-fun V_A.d1_0_1 ((in0 Real) (in1 Real)) Real (* (- 1.0 (* (V_A.h1_0 in0 in1) (V_A.h1_0 in0 in1))) (- 0.25)))
(define-fun V_A.d1_1_0 ((in0 Real) (in1 Real)) Real (* (- 1.0 (* (V_A.h1_1 in0 in1) (V_A.h1_1 in0 in1))) 0.1000000000000000055511151231257827021181583404541015625))
(define-fun V_A.d1_1_1 ((in0 Real) (in1 Real)) Real (* (- 1.0 (* (V_A.h1_1 in0 in1) (V_A.h1_1 in0 in1))) 0.75))
(define-fun V_A.d1_2_0 ((in0 Real) (in1 Real)) Real (* (- 1.0 (* (V_A.h1_2 in0 in1) (V_A.h1_2 in0 in1))) (- 1.0)))
(define-fun V_A.d1_2_1 ((in0 Real) (in1 Real)) Real (* (- 1.0 (* (V_A.h1_2 in0 in1) (V_A.h1_2 in0 in1))) 0.299999999999999988897769753748434595763683319091796875))
(define-fun V_A.grad0 ((in0 Real) (in1 Real)) Real (+ (V_A.d1_0_0 in0 in1) (* (- 0.5) (V_A.d1_1_0 in0 in1)) (* 0.25 (V_A.d1_2_0 in0 in1))))
(define-fun V_A.grad1 ((in0 Real) (in1 Real)) Real (+ (V_A.d1_0_1 in0 in1) (* (- 0.5) (V_A.d1_1_1 in0 in1)) (* 0.25 (V_A.d1_2_1 in0 in1))))
(assert (<= (- 2.0) A.x))
(assert (<= A.x 2.0))
(assert (<= (- 2.0) A.y))
(assert (<= A.y 2.0))
(assert (<= (- 1.0) B.z))
(assert (<= B.z 1.0))
(assert (<= 0.2 (V_A A.x A.y)))
(assert (<= (V_A A.x A.y) 0.8))
(assert (<= (* 0.5 (* B.z B.z)) 0.45))
(assert (> (+ (* A.y (V_A.grad0 A.x A.y)) (* 0.1 B.z (V_A.grad1 A.x A.y)) (* (+ (- A.x) (- A.y)) (V_A.grad1 A.x A.y))) (- 0.0001)))
(check-sat)
(exit)
