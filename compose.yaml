# Generated from the dataflow table (evplanner/dataflow/graph.py) by `evplanner compose -o compose.yaml`:
# edit the table, not this file (a test fails when they differ).
# The evplanner services in process-compose's schema: `process-compose up` runs this file
# unchanged, and so does the built-in supervisor, `evplanner up -f compose.yaml`.
# EVP_RUN (run id), EVP_ROUTER (router endpoint) and EVP_RECORDINGS (folder) may be set in the environment.
# Fly on the running pipeline with: evplanner fly --connect tcp/127.0.0.1:7447 --run-id demo [--tracker ev|depth]
# Restarts: a process that keeps exiting is restarted at most `availability.max_restarts` times within
# 60 s, then marked `failed` (`evplanner ps`) while the others keep running; without max_restarts the
# limit is 5 (0 means unlimited, as in process-compose, which counts over the process's lifetime instead).
# The recorder splits by flight: <EVP_RECORDINGS>/<EVP_RUN>_<n>.mcap, n = 0, 1, ... (one flight each),
# each written as <name>.part until finished; it announces each file on evp/<run>/rec/status.
version: "0.5"

processes:
  router:
    command: python -m evplanner.services.router --listen "${EVP_ROUTER:-tcp/127.0.0.1:7447}" --run "${EVP_RUN:-demo}"
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive router --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  sim:
    command: python -m evplanner.services.sim --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive sim --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  event_sensor:
    command: python -m evplanner.services.sensor --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}" --kind events
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive event_sensor --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  depth_sensor:
    command: python -m evplanner.services.sensor --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}" --kind depth
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive depth_sensor --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  frame_sensor:
    command: python -m evplanner.services.sensor --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}" --kind frame
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive frame_sensor --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  tracker_ev:
    command: python -m evplanner.services.tracker --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}" --kind ev
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive tracker_ev --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  tracker_depth:
    command: python -m evplanner.services.tracker --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}" --kind depth
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive tracker_depth --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  tracker_frame:
    command: python -m evplanner.services.tracker --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}" --kind frame
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive tracker_frame --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  pgnn:
    command: python -m evplanner.services.pgnn --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive pgnn --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  planner:
    command: python -m evplanner.services.planner --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive planner --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  controller:
    command: python -m evplanner.services.controller --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive controller --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}

  recorder:
    command: python -m evplanner.services.recorder --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}" --output "${EVP_RECORDINGS:-recordings}/${EVP_RUN:-demo}.mcap" --split flight
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    shutdown: {signal: 15, timeout_seconds: 3}

  monitor:
    command: python -m evplanner.services.monitor --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"
    depends_on: {router: {condition: process_healthy}}
    availability: {restart: on_failure, backoff_seconds: 1}
    readiness_probe:
      exec: {command: 'python -m evplanner alive monitor --run "${EVP_RUN:-demo}" --connect "${EVP_ROUTER:-tcp/127.0.0.1:7447}"'}
      period_seconds: 1
      timeout_seconds: 10
      failure_threshold: 30
    shutdown: {signal: 15, timeout_seconds: 2}
