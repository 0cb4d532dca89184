"""The pure maths of zentrack, vectorised over N robots (arrays of shape (N,)).

Nothing in this package touches a transport, a clock or a file: it takes arrays
and parameters and returns arrays. The services, the offline simulator, the
log tools and the tests all call it directly.
"""
