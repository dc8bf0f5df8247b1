"""The router service: the embedded zenoh router (a Python session in router mode) listening on
the deployment's explicit endpoint, multicast scouting off. Every other service is a client."""

from __future__ import annotations

from services.base import ServiceBase


class RouterService(ServiceBase):
    kind = "router"
    tick_hz = 10.0
    bus_mode = "router"
