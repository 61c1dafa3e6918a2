"""depth_sensor: depth camera (frame rate, readout delay, range limits, noise) on the sim's depth. In: camera frames, resets. Out: depth frames, acks."""

from evplanner.bus.service import main_for
from evplanner.nodes.serve import role_spec

SPEC = role_spec("depth_sensor", __doc__)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
