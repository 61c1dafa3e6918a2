"""event_sensor: ESIM-style event camera on the sim's intensity frames. In: camera frames, resets. Out: event batches (tonic layout), acks."""

from evplanner.bus.service import main_for
from evplanner.nodes.serve import role_spec

SPEC = role_spec("event_sensor", __doc__)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
