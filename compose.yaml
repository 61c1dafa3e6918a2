# evplanner services in process-compose's schema (https://f1bonacc1.github.io/process-compose/).
# Stub for now: the dataflow services (router, sim, controller, planner, recorder, viewer, sensors,
# trackers, pgnn) are added with the dataflow issue. Until then one process flies the whole loop.
version: "0.5"
processes:
  fly:
    command: evplanner fly --json
    availability:
      restart: "no"
