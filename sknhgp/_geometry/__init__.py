"""Geometry of the constraint: orthonormal frames of D_q = ker A(q) and P(q), and the
constraint callables whose constants can be learned.
"""
