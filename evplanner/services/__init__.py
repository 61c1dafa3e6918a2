"""The services: one module per process, each running its `ServiceSpec` from
`evplanner.runtime.services` (the streams come from the dataflow table). Run one with
`python -m evplanner.services.<name> --run RUN --connect tcp/HOST:PORT`; `evplanner.services.router`
is the Zenoh router. The library never imports this package: a pipeline of threads
(`evplanner fly`) takes the same specs from `evplanner.runtime.services`."""
