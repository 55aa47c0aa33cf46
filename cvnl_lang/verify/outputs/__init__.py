"""What a run writes: certificate.json, report, plots, SMT-LIB files and their manifest."""
