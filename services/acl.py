"""Access control for the zenoh router: who may publish what on the bus.

The safety policy of docs/architecture.md in zenoh 1.x's ACL vocabulary (rules, subjects,
policies): only the
planner may publish robot setpoints, only robot services publish robot state, sensors only come
from the sensor bridges (and the SITL world), the object state only from the estimator, and
only the operator commands: a query on the services' commands (`rw/1/ctl/**`, the planner's
start, stop, abort, heading, waypoint, ...) is let in from the operator identity alone (`rockwalk
ctl`, the live server: services/viz.py), except `status`, which anyone may ask. Everyone
authenticated may subscribe, serve queries and announce liveliness on `rw/**`. Unknown clients are
refused at the transport by user/password authentication (or mutual TLS, whose certificate
common names are matched the same way).

Both the field `zenohd` config (docker/zenoh/zenohd.json5) and the embedded router are made from
`access_control()` so they cannot drift apart.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

VERSION = "1"

READ_MESSAGES = ["declare_subscriber", "reply", "declare_queryable",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
# queries: the commands (rw/1/ctl/<service>/<cmd>) come in from the operator only; every
# session may receive queries (a queryable's egress) and ask for a service's status
CTL = f"rw/{VERSION}/ctl/**"
CTL_STATUS = f"rw/{VERSION}/ctl/*/status"
COMMANDERS = ("operator",)

# role -> key expressions it may put (ingress at the router)
PUBLISH: dict[str, list[str]] = {
    "planner": [f"rw/{VERSION}/robot/*/setpoint", f"rw/{VERSION}/gait/**",
                f"rw/{VERSION}/viz/**"],
    "robot": [f"rw/{VERSION}/robot/*/state"],
    "estimator": [f"rw/{VERSION}/object/**"],
    "sensor": [f"rw/{VERSION}/sensor/**"],
    "sim": [f"rw/{VERSION}/sim/**", f"rw/{VERSION}/sensor/**", f"rw/{VERSION}/viz/**"],
    "logger": [],
    "operator": [],
}
COMMON_PUBLISH = [f"rw/{VERSION}/health/**"]


def access_control(users: Mapping[str, Iterable[str]], *, cert_common_names: bool = True
                   ) -> dict[str, Any]:
    """The `access_control` section for the router.

    `users` maps a role (keys of PUBLISH) to the usernames (or certificate common names) of
    the services that have it, e.g. {"planner": ["planner"], "robot": ["quad0", "quad1"]}."""
    unknown = sorted(set(users) - set(PUBLISH))
    if unknown:
        raise ValueError(f"unknown role(s) {', '.join(unknown)}; roles: {', '.join(PUBLISH)}")
    # egress 'put' on rw/** lets subscribers receive what they subscribed to; the ingress
    # rules decide who may publish.
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": READ_MESSAGES, "key_exprs": ["rw/**"]},
    ]
    rules.append({"id": "receive", "permission": "allow", "flows": ["egress"],
                  "messages": ["put", "delete"], "key_exprs": ["rw/**"]})
    rules.append({"id": "publish-common", "permission": "allow", "flows": ["ingress"],
                  "messages": ["put", "delete"], "key_exprs": COMMON_PUBLISH})
    rules.append({"id": "serve-queries", "permission": "allow", "flows": ["egress"],
                  "messages": ["query"], "key_exprs": ["rw/**"]})
    rules.append({"id": "ask-status", "permission": "allow", "flows": ["ingress"],
                  "messages": ["query"], "key_exprs": [CTL_STATUS]})
    rules.append({"id": "command", "permission": "allow", "flows": ["ingress"],
                  "messages": ["query"], "key_exprs": [CTL]})
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for role, names in users.items():
        names = sorted(set(names))
        if not names:
            continue
        rule_ids = ["read", "receive", "publish-common", "serve-queries", "ask-status"]
        if role in COMMANDERS:
            rule_ids.append("command")
        if PUBLISH[role]:
            rules.append({"id": f"publish-{role}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put", "delete"], "key_exprs": PUBLISH[role]})
            rule_ids.append(f"publish-{role}")
        subj: dict[str, Any] = {"id": role, "usernames": names}
        if cert_common_names:
            subjects.append({"id": f"{role}-tls", "cert_common_names": names})
            policies.append({"id": f"{role}-tls", "rules": rule_ids, "subjects": [f"{role}-tls"]})
        subjects.append(subj)
        policies.append({"id": role, "rules": rule_ids, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


FIELD_USERS: dict[str, list[str]] = {
    "planner": ["planner"],
    "estimator": ["estimator"],
    "logger": ["logger"],
    "sensor": ["mocap", "imu"],
    "robot": ["quad0", "quad1", "arm0", "arm1"],
    "operator": ["operator"],
}


def zenohd_config(listen: list[str], users: Mapping[str, Iterable[str]] = FIELD_USERS,
                  dictionary_file: str = "/etc/zenoh/users.txt",
                  tls: Mapping[str, str] | None = None) -> dict[str, Any]:
    """A complete zenohd router config: explicit endpoints, multicast off, ACL, auth."""
    cfg: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": listen},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "access_control": access_control(users, cert_common_names=tls is not None),
        "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}},
    }
    if tls is not None:
        cfg["transport"]["link"] = {"tls": dict(tls)}
        del cfg["transport"]["auth"]
    return cfg


def write_field_configs(folder: Path) -> list[Path]:
    """Write docker/zenoh/zenohd.json5 (user/password) and zenohd-tls.json5 (mutual TLS)."""
    folder.mkdir(parents=True, exist_ok=True)
    header = "// Generated by `python -m services.acl docker/zenoh`; edit services/acl.py.\n"
    plain = zenohd_config(["tcp/0.0.0.0:7447"])
    tls = zenohd_config(
        ["tls/0.0.0.0:7447"],
        tls={"root_ca_certificate": "/etc/zenoh/certs/ca.pem",
             "listen_private_key": "/etc/zenoh/certs/router-key.pem",
             "listen_certificate": "/etc/zenoh/certs/router.pem",
             "enable_mtls": "true", "verify_name_on_connect": "false"},
    )
    tls["transport"]["link"]["tls"]["enable_mtls"] = True
    tls["transport"]["link"]["tls"]["verify_name_on_connect"] = False
    out = []
    for name, cfg in (("zenohd.json5", plain), ("zenohd-tls.json5", tls)):
        p = folder / name
        p.write_text(header + json.dumps(cfg, indent=2) + "\n")
        out.append(p)
    return out


if __name__ == "__main__":
    import sys

    for p in write_field_configs(Path(sys.argv[1] if len(sys.argv) > 1 else "docker/zenoh")):
        print(f"wrote {p}")
