"""Services: one module per process, each running its `ServiceSpec` from `evplanner.runtime.services`
(the streams come from the dataflow table). Run one with `python -m services.<name> --run RUN
--connect tcp/HOST:PORT`; `services.router` is the Zenoh router."""
