"""Running pipelines: the service definitions, a private pipeline for `fly`, the flight client, the supervisor."""
