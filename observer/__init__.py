"""Observer mathematics, free of I/O: plant model, Lipschitz analysis, LMI gain design, discrete observers, and the
root of the exception tree. Imports numpy, scipy, cvxpy and numba only (no other project package)."""
