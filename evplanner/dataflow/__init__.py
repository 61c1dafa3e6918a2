"""Node logic, transport-free: each core turns typed input messages into typed output messages.

The in-process flight calls the cores in a fixed order; each Zenoh service wraps one core. Since
both paths exchange the same messages, an in-process flight and a lockstep flight over Zenoh are
the same computation (float64 survives msgpack exactly).
"""
