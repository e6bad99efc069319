"""Observer mathematics: plant model, Lipschitz analysis, LMI gain design, discrete observers.

Free of I/O. Imports numpy, scipy and cvxpy only.
"""
