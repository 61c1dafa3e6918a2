"""The dataflow, transport-free: the table of every process and its streams (`graph`), the node
cores (each turns typed input messages into typed output messages), lockstep as objects
(`lockstep`), the service loops around them (`serve`, the only part that touches a `bus.Node`)
and the in-process reference flight (`flight`). Since both paths exchange the same messages in
the same order, an in-process flight and a lockstep flight over Zenoh are the same computation
(float64 survives msgpack exactly).
"""
