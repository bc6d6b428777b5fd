"""Simulate, estimate, compare with truth: the loop the statistical tests and `make
bench` share (``simbench.estimate``), and the studies both run (``simbench.flicker``).

A floor above the product's estimator/ and drivers/mock/ (it feeds the simulated
world's blocks to the real estimator): tests/ and perf/ import it; nothing in bench/,
estimator/, drivers/, recordings/ or common/ does.
"""
