"""`rockwalk warmup [CONFIG ...]`: compile every numba kernel the services of the deployments use
(each service's own warm-up, as it runs before it says ready), so the first run of a fresh
install loads them from numba's cache instead of compiling them in several processes at once.
`make venv` and the Docker image run it once; the cache lives next to the sources, or in
NUMBA_CACHE_DIR. Default: the SITL deployment of every setting's field file (`rockwalk sitl
--print-config`: the field's services and the world)."""

from __future__ import annotations

import time
from pathlib import Path

from cli.common import CliError, add_json_flag, emit


def register(sub) -> None:
    p = sub.add_parser("warmup", help="compile the kernels every service uses (install step)")
    p.add_argument("configs", nargs="*", metavar="CONFIG",
                   help="deployment TOML files (default: the SITL deployment of every "
                        "setting's field file)")
    p.add_argument("--quiet", action="store_true",
                   help="print only the summary line (and the deployments skipped)")
    add_json_flag(p, ("seconds", "deployments", "services", "compiled", "loaded", "skipped",
                      "warm_ups"))
    p.set_defaults(func=run)


def default_configs(folder: Path) -> list[Path]:
    """The SITL deployment of every setting's field file, written into `folder`."""
    from cli.commands.sitl import sitl_config
    from services.sitl import SETTINGS, field_file

    out = []
    for s in SETTINGS:
        if field_file(s).is_file():
            p = folder / f"sitl-{s}.toml"
            p.write_text(sitl_config(s)[0])
            out.append(p)
    return out


def warm_deployment(path: Path) -> list[dict]:
    """Each service of the deployment at `path` that has a warm-up: run it (services.kernels:
    what it compiled or loaded and how long it took). A deployment or service that cannot run
    (services.config.ConfigError) is reported as skipped, with the reason."""
    from services.base import ServiceBase
    from services.config import ConfigError, load_deployment
    from services.kernels import timed_warm_up
    from services.run import service_class

    try:
        dep = load_deployment(path)
    except ConfigError as e:
        return [{"config": str(path), "service": "", "skipped": str(e)}]
    out = []
    for svc in dep.services.values():
        cls = service_class(svc.kind)
        if cls.warm_up is ServiceBase.warm_up:
            continue  # no compiled kernels on its path
        row = {"config": str(path), "service": svc.name}
        try:
            w = timed_warm_up(cls(dep, svc).warm_up)
        except ConfigError as e:
            out.append({**row, "skipped": str(e)})
            continue
        out.append({**row, "seconds": round(w.seconds, 2), "compiled": w.compiled,
                    "loaded": w.loaded})
    return out


def run(args) -> int:
    import tempfile

    with tempfile.TemporaryDirectory(prefix="rw-warmup-") as tmp:
        return _run(args, [Path(c) for c in args.configs] or default_configs(Path(tmp)))


def _run(args, paths: list[Path]) -> int:
    if not paths:
        raise CliError("no deployment files found: give CONFIG paths")
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise CliError(f"no such deployment file: {', '.join(missing)}")
    t0 = time.perf_counter()
    rows: list[dict] = []
    for p in paths:
        done = warm_deployment(p)
        rows.extend(done)
        if not args.json:
            for r in done:
                if args.quiet and "skipped" not in r:
                    continue
                what = (f"skipped: {r['skipped']}" if "skipped" in r else
                        f"{r['seconds']:6.2f} s  {r['compiled']:3d} compiled  "
                        f"{r['loaded']:3d} from the cache")
                print(f"warmup {p.name:32s} {r['service']:14s} {what}", flush=True)
    ran = [r for r in rows if "skipped" not in r]
    summary = {"seconds": round(time.perf_counter() - t0, 1), "deployments": len(paths),
               "services": len(ran), "compiled": sum(r["compiled"] for r in ran),
               "loaded": sum(r["loaded"] for r in ran),
               "skipped": [r for r in rows if "skipped" in r]}
    if args.json:
        emit({**summary, "warm_ups": ran}, True)
    else:
        print(f"warmup: {summary['services']} service warm-ups of {len(paths)} deployments "
              f"in {summary['seconds']:.1f} s ({summary['compiled']} kernels compiled, "
              f"{summary['loaded']} loaded from the cache, {len(summary['skipped'])} skipped)")
    return 0
