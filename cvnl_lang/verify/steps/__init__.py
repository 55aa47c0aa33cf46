"""The mathematics of the paper's steps: isolated levels (Step 0), network local stability
(Step 1: ``local.network_local``, ``local_weighted``, ``mmatrix``) and the reach chains (Steps 2-3:
``chain.chain``), guided by the numeric estimates of ``estimate``."""
