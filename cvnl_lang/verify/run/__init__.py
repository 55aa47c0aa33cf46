"""Running a verification: load and derive the model, bind candidates, run the strategy's steps
(``strategy.run_strategy``) and hand the outcome to ``verify.outputs``; see ``verify/README.md``."""
