"""One process per microservice: the bus (zenoh sessions, key expressions, message types),
the service base, the services (router, sim, estimator, planner, robot, logger) and the
launcher. See the README, "Running it as a system"."""
