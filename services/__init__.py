"""Services: one thin module per dataflow node (sim, sensors, tracker, pgnn, planner, controller,
recorder, viewer, router), each a loop of typed inputs -> library call -> typed outputs.

The Zenoh node runtime and the first services arrive with the dataflow issue; the library in
`evplanner/` is already transport-free so that each service stays a short wire-up.
"""
