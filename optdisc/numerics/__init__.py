"""The numeric kernels: the discrete Lyapunov solver and stability test (:mod:`.lyapunov`),
the frame integrals of the matrix exponential (:mod:`.integrals`) and the BLAS threads they
run with (:mod:`.threads`).
"""

__all__: list[str] = []
