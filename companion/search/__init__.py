"""The search as data: measurements paired with the vehicle track, the estimate, the density
history, the plan request and the termination test. Sans-I/O: used alike by the live mission,
``companion replay`` and ``companion sim``."""
