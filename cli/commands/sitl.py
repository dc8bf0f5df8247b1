"""`rockwalk sitl [--setting S | --config FILE] --duration SECONDS --out DIR`: the whole system
as separate processes over a real zenoh router, on the deployment file the field runs, with the
world standing in for its hardware (services/sitl.py: every substitution is printed and goes
into the report). Launch, start the gait, walk, stop, and write DIR/run.mcap, DIR/report.json,
DIR/report.md and the plots."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from cli.common import CliError, Range, add_json_flag, emit, number

ROBOT_TYPES = ("as-configured", "sim")
ESTIMATORS = ("as-configured", "filter", "truth")


def register(sub) -> None:
    from cli.common import add_setting_arg

    p = sub.add_parser("sitl", help="run a SITL walk of a deployment end to end and report it",
                       description="Run the setting's field deployment "
                       "(docker/config/field-SETTING.toml) or a deployment file with the world "
                       "standing in for its hardware: every hardware endpoint swapped for its "
                       "emulator on loopback, nothing else; `make sitl` runs dual-quad-cable.")
    src = p.add_mutually_exclusive_group()
    add_setting_arg(src, default="dual-quad-cable")
    src.add_argument("--config", metavar="FILE",
                     help="run this deployment file instead (its world: the world file of its "
                          "[deployment].setting, or --world)")
    p.add_argument("--world", metavar="FILE",
                   help="the world file (default: sim/worlds/SETTING.toml)")
    p.add_argument("--robot-type", default="as-configured", choices=ROBOT_TYPES,
                   help="as-configured: the deployment's own robots through their device "
                        "emulators; sim: every robot the emulator-free robot model")
    p.add_argument("--estimator", default="as-configured", choices=ESTIMATORS,
                   help="as-configured, filter, or truth (the world's ground truth passed "
                        "through instead of the filter)")
    number(p, "--duration", Range(0.0, 86400.0, "s", hi_in=True), default=90.0,
           help="seconds of walking after the start command")
    number(p, "--circle", Range(0.0, 100.0, "m"),
           help="walk along a circle of this radius, counter-clockwise, laid out from where "
                "and how the object walks off (the planner's circle command; the report "
                "gives the radius error and the turn)")
    p.add_argument("--out", default="runs/sitl", metavar="DIR", help="run directory")
    p.add_argument("--live", action="store_true",
                   help="serve the run live to Foxglove (the live server, a viz service: "
                        "ws://127.0.0.1:8765, docs/foxglove.md)")
    number(p, "--live-port", Range(0, 65535, lo_in=True, hi_in=True, integer=True),
           metavar="PORT", default_text="8765",
           help="the live server's port (0: a free one, printed with the substitutions); "
                "implies --live")
    p.add_argument("--print-config", action="store_true",
                   help="print the SITL deployment (TOML, the substitutions as comments) and "
                        "exit without running")
    p.add_argument("--verbose", action="store_true", help="also print the services' log")
    add_json_flag(p)
    p.set_defaults(func=run)


def config_for(setting: str) -> Path:
    """The deployment file of a setting name, or the path given."""
    from services.sitl import SETTINGS, field_file

    p = Path(setting)
    if p.suffix == ".toml":
        if not p.is_file():
            raise CliError(f"deployment file {p} does not exist")
        return p
    if setting not in SETTINGS:
        raise CliError(f"unknown setting '{setting}'; one of {', '.join(SETTINGS)}")
    p = field_file(setting)
    if not p.is_file():
        raise CliError(f"the {setting} deployment {p} does not exist")
    return p


def sitl_config(setting: str, robot_type: str | None = None, estimator: str | None = None,
                world: str | None = None, ports=None, live_port: int | None = None
                ) -> tuple[str, list, Path]:
    """The SITL deployment (TOML text) of a setting or deployment file, its substitutions and
    the source file. `live_port`: the live server on it (0: a free port, chosen here)."""
    import tomli_w

    from services.sitl import FreePorts, SitlError, Substitution, load_toml, sitl_deployment
    from services.sitl import world_file as default_world

    src = config_for(setting)
    try:
        raw = load_toml(src, "deployment file")
        setting_name = str(raw.get("deployment", {}).get("setting", ""))
        wpath = Path(world) if world else default_world(setting_name)
        wraw = load_toml(wpath, "world file")
        ports = ports or FreePorts()
        if live_port == 0:
            live_port = ports("tcp")
        out, subs = sitl_deployment(raw, wraw, ports, robot_type if robot_type == "sim"
                                    else None, live_port)
    except SitlError as e:
        raise CliError(f"{src}: {e}") from None
    if estimator in ("filter", "truth"):
        for name, s in out.get("services", {}).items():
            if s.get("kind") == "estimator" and s.get("backend", "filter") != estimator:
                subs.append(Substitution(f"services.{name}.backend", s.get("backend", "filter"),
                                         estimator, f"--estimator {estimator}"))
                s["backend"] = estimator
    return tomli_w.dumps(out), subs, src


class Tee:
    """The launcher's one log stream: into the run's launch.log, and stderr if verbose."""

    def __init__(self, path: Path, echo: bool) -> None:
        self.f = open(path, "w")  # noqa: SIM115 - closed by close()
        self.echo = echo

    def write(self, s: str) -> None:
        self.f.write(s)
        if self.echo:
            sys.stderr.write(s)

    def flush(self) -> None:
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def wait_planner(session, timeout: float) -> dict:
    """Until the planner answers and acts on fresh object states (the estimator is up and its
    states arrive in time)."""
    from services.bus import call
    from services.messages import Keys

    deadline = time.monotonic() + timeout
    last = "no answer"
    while time.monotonic() < deadline:
        try:
            ans = call(session, Keys.ctl("planner", "status"), {}, timeout=1.0)
            age = ans.get("state_age_s")
            if ans.get("ok") and age is not None and age < 0.5:
                return ans
            last = ans.get("error") or ("no fresh object state (the last acted on "
                                        f"{age if age is not None else 'never'} s ago)")
        except (TimeoutError, RuntimeError) as e:
            last = str(e)
        time.sleep(0.3)
    raise CliError(f"the planner was not ready within {timeout:.0f} s: {last}")


STOP_WAIT_S = 30.0      # STOP + RAISE normally end well within this
STOP_WAIT_MAX_S = 150.0  # while the rocking keeps dying down, the wait is extended to this
STOP_EXTEND_S = 15.0     # by this much past each new low of the step energy


def wait_stopped(session, emit_line) -> dict:
    """Until the gait is back in IDLE (or ABORT) after a stop. STOP may take long when its
    tilts no longer take energy out and the rolling loss alone damps the rocking: while each
    new low of the step energy is 5 % under the last, and while the object is being raised,
    the wait goes on (STOP_EXTEND_S past it, up to STOP_WAIT_MAX_S),
    with a progress line every 10 s. A status request that times out is asked again (it cut
    the wait short in RAISE once, on a loaded machine). Returns the planner's last status."""
    from services.bus import call
    from services.messages import Keys

    t0 = time.monotonic()
    deadline, best, said, e0, st = t0 + STOP_WAIT_S, float("inf"), t0, None, {}
    while (now := time.monotonic()) < deadline:
        try:
            st = call(session, Keys.ctl("planner", "status"), {}, timeout=1.0)
        except TimeoutError:  # a planner busy for a moment: ask again until the deadline
            time.sleep(0.5)
            continue
        if st.get("phase") in ("IDLE", "ABORT"):
            break
        if st.get("phase") == "RAISE":  # a few seconds from IDLE: never cut it short
            deadline = min(t0 + STOP_WAIT_MAX_S, max(deadline, now + STOP_EXTEND_S))
        e = st.get("energy")
        if isinstance(e, (int, float)) and e < 0.95 * best:
            best, e0 = e, e0 if e0 is not None else e
            deadline = min(t0 + STOP_WAIT_MAX_S, max(deadline, now + STOP_EXTEND_S))
        if now - said >= 10.0 and e0:
            said = now
            emit_line(f"stopping: {st.get('phase')} for {now - t0:.0f} s, step energy "
                      f"{100 * best / e0:.0f} % of the walk's")
        time.sleep(0.5)
    return st


def wait_robots(session, names: list[str], timeout: float) -> None:
    """Until every named robot service is up (its liveliness token: after connect and, for an
    arm, after its move to the start)."""
    from services.bus import Bus

    bus = Bus(session, "sitl")
    deadline = time.monotonic() + timeout
    up: list[str] = []
    while time.monotonic() < deadline:
        up = bus.alive(timeout=1.0)
        if all(n in up for n in names):
            return
        time.sleep(0.5)
    missing = [n for n in names if n not in up]
    raise CliError(f"robot service(s) {missing} not ready within {timeout:.0f} s (connected "
                   "and at the start?); see the run's launch.log")


def wait_robots_ok(session, ids: list[str], timeout: float, settle: float = 1.0) -> None:
    """Until every robot has said ok for `settle` seconds on end (a controller that restarts
    its control script just after the move to the start says not ok for a moment: starting
    the gait then would abort it)."""
    from services.bus import Bus
    from services.messages import Keys

    bus = Bus(session, "sitl")
    since: dict[str, float | None] = {i: None for i in ids}
    last: dict[str, str] = {}

    def on_state(_key: str, msg) -> None:
        now = time.monotonic()
        last[msg.robot_id] = msg.mode
        if not msg.ok:
            since[msg.robot_id] = None
        elif since.get(msg.robot_id) is None:
            since[msg.robot_id] = now

    for i in ids:
        bus.subscribe(Keys.robot_state(i), on_state)
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            now = time.monotonic()
            if all(t is not None and now - t >= settle for t in since.values()):
                return
            time.sleep(0.1)
    finally:
        bus.undeclare_all()
    bad = {i: last.get(i, "no state") for i, t in since.items() if t is None}
    raise CliError(f"robot(s) not ok within {timeout:.0f} s: {bad}; see the run's launch.log")


def run_sitl(setting: str, robot_type: str | None, duration: float, out: Path,
             verbose: bool = False, kill: list[tuple[float, str]] | None = None,
             progress_cb=None, estimator: str | None = None, world: str | None = None,
             on_substitutions=None, live_port: int | None = None,
             circle: float | None = None) -> dict:
    """Run one SITL walk of a setting's deployment (or a deployment file); returns the report
    (also written to out/). robot_type "sim": every robot the emulator-free model. `kill`:
    (seconds after the start command, service) pairs to SIGKILL mid-run (fault injection).
    `live_port`: the live server on it (0: a free one; the report's `live` says where).
    `circle`: the planner is told to walk a circle of this radius before the start."""
    from firmware_bridge.robot import robot_class
    from services.bus import BusConfig, call, open_session
    from services.config import ConfigError, load_deployment
    from services.launcher import Launcher
    from services.messages import Keys

    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("run*.mcap"):
        old.unlink()
    for old in [*out.glob("robot-*.json"), *out.glob("sim-world.json"),
                *out.glob("px4-faults.json")]:
        old.unlink()
    text, subs, src = sitl_config(setting, robot_type, estimator, world, live_port=live_port)
    if on_substitutions is not None:
        on_substitutions(subs)
    cfg = out / "deployment.toml"
    cfg.write_text(_commented(text, subs, src))
    router = next(s.now for s in subs if s.key == "bus.router")
    env = {"RW_ROUTER": router, "RW_RUN_DIR": str(out.resolve())}
    os.environ.update(env)
    try:
        dep = load_deployment(cfg)
    except ConfigError as e:
        raise CliError(str(e)) from None
    _check_ur_ports(dep)
    tee = Tee(out / "launch.log", verbose)
    launcher = Launcher(cfg, dep, out=tee, env=env)
    answers: dict = {}
    failure: str | None = None  # why the walk never started (the report still written)
    t_start = time.monotonic()
    caps = {s.robot_id: robot_class(s.robot_type) for s in dep.robots()}
    try:
        launcher.start()
        session = open_session(BusConfig(mode="client", connect=[router]), timeout=20.0)
        try:
            try:
                wait_planner(session, 90.0)
                robots = [s.name for s in dep.robots()]
                # robots with hardware (an emulator in SITL) move to the start first (prepare)
                slow = any(c.emulator for c in caps.values())
                wait_robots(session, robots, 180.0 if slow else 30.0)
                # as long as a vehicle awaits the planner's first setpoint (await_planner_s)
                wait_robots_ok(session, [s.robot_id for s in dep.robots()], 90.0 if slow
                               else 10.0)
                if circle is not None:
                    answers["circle"] = call(session, Keys.ctl("planner", "circle"),
                                             {"radius": float(circle)})
                    if not answers["circle"].get("ok"):
                        raise CliError("the planner refused the circle: "
                                       f"{answers['circle'].get('error', answers['circle'])}")
                answers["start"] = call(session, Keys.ctl("planner", "start"), {})
                if not answers["start"].get("ok"):
                    raise CliError("the planner refused start: "
                                   f"{answers['start'].get('error', answers['start'])}")
            except CliError as e:
                failure = str(e)
                launcher.emit(f"no walk: {failure}")
                duration = 0.0
            flying = any(c.flies for c in caps.values())
            t0 = time.monotonic()
            pending = sorted(kill or [])
            while (el := time.monotonic() - t0) < duration:
                while pending and el >= pending[0][0]:
                    _, name = pending.pop(0)
                    p = launcher.proc(name)
                    if p.popen is not None:
                        launcher.emit(f"fault injection: SIGKILL {name}")
                        p.popen.kill()
                if progress_cb:
                    progress_cb(el / duration)
                time.sleep(0.2)
            try:
                if failure is not None:
                    raise RuntimeError("not started")
                answers["stop"] = call(session, Keys.ctl("planner", "stop"), {})
                st = wait_stopped(session, launcher.emit)
                if flying:  # slacken the cables and land (planner.flight), then disarm
                    for _ in range(60):
                        try:
                            st = call(session, Keys.ctl("planner", "status"), {}, timeout=1.0)
                        except TimeoutError:
                            time.sleep(0.5)
                            continue
                        if (st.get("flight") or {}).get("phase") == "DONE":
                            break
                        time.sleep(0.5)
                    time.sleep(8.0)  # the descent (~3 s) and PX4's auto-disarm (2 s)
                answers["status"] = st
            except (TimeoutError, RuntimeError) as e:
                if failure is None:
                    answers["stop_error"] = str(e)
        finally:
            session.close()
    finally:
        launcher.stop()
        tee.close()
    from analysis.report import analyse, judge, markdown, plots

    log = out / "run.mcap"
    if not log.is_file():
        raise CliError(f"no log was written ({log}); "
                       f"{failure + '; ' if failure else ''}see {out / 'launch.log'}")
    rep = analyse(log)
    rep["outcome"], rep["outcome_reason"] = judge(rep, [s.robot_id for s in dep.robots()],
                                                  failure)
    rep["failure"] = failure
    figs = plots(log, out)
    rep["plots"] = [Path(f).name for f in figs]
    rep["setting"] = dep.deployment.setting
    rep["deployment"] = str(src)
    rep["robot_type"] = robot_type or "as configured"
    rep["substitutions"] = [s.as_dict() for s in subs]
    rep["live"] = live_url(dep)
    for s in dep.robots():
        rb = rep["robots"].setdefault(s.robot_id, {})
        rb["type"] = s.robot_type
        if caps[s.robot_id].fixed_base:
            rb["model"] = str(s.params.backend.get("model", ""))
            rb["host"] = str(s.params.backend.get("host", ""))
    rep["wall_s"] = time.monotonic() - t_start
    rep["restarts"] = {p.name: p.restarts for p in launcher.procs}
    rep["commands"] = {k: v for k, v in answers.items() if k != "status"}
    (out / "report.json").write_text(json.dumps(_clean(rep), indent=1) + "\n")
    (out / "report.md").write_text(markdown(rep, figs))
    return rep


def live_url(dep) -> str | None:
    """Where the deployment's live server listens (ws://HOST:PORT), None without one."""
    for s in dep.services.values():
        if s.kind == "viz":
            return f"ws://{s.params.host}:{s.params.port}"
    return None


def _commented(text: str, subs: list, src: Path) -> str:
    """The SITL deployment with a header: where it comes from and what SITL changed."""
    head = [f"# The SITL deployment of {src}: that file with these substitutions", "#"]
    head += [f"#   {s.line()}" for s in subs]
    return "\n".join(head) + "\n\n" + text


def _check_ur_ports(dep) -> None:
    """A clear error before launching if the UR emulators could not get their ports."""
    import fcntl

    from firmware_bridge.robot import robot_class
    from sim.ur_emulator.ports import UR_LOCK, take_ur_lock, ur_ports_busy

    hosts = [str(s.params.backend.get("host", "127.0.0.1")) for s in dep.robots()
             if robot_class(s.robot_type).emulator == "ur"]
    if not hosts:
        return
    with open(UR_LOCK, "w") as f:
        if not take_ur_lock(f, 300.0, 0.5):  # another run (tests/ur, another SITL) holds it
            raise CliError(f"the UR emulator lock {UR_LOCK} was held by another run "
                           "(tests/ur or another SITL) for 5 min; retry later")
        try:
            for h in hosts:
                why = ur_ports_busy(h)
                if why:
                    raise CliError(f"cannot run the UR emulator: {why}")
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _clean(v):
    from cli.common import _clean as c

    return c(v)


def run(args) -> int:
    """Exit 0 only when the run walked (or walked degraded: its reason on stderr); otherwise
    1 with one line on stderr saying why. The report is written either way."""
    from analysis.report import KEYS, OK_OUTCOMES
    from cli.common import progress

    source = args.config or args.setting
    robot_type = None if args.robot_type == "as-configured" else args.robot_type
    estimator = None if args.estimator == "as-configured" else args.estimator
    live_port = args.live_port if args.live_port is not None else (8765 if args.live
                                                                     else None)
    if args.print_config:
        text, subs, src = sitl_config(source, robot_type, estimator, args.world,
                                      live_port=live_port)
        sys.stdout.write(_commented(text, subs, src))
        return 0
    if not args.duration > 0:
        raise CliError("--duration must be > 0 s")
    out = Path(args.out)

    def show(subs: list) -> None:
        if not args.json:
            sys.stderr.write("SITL substitutions (the world for the hardware):\n")
            for s in subs:
                sys.stderr.write(f"  {s.line()}\n")

    with progress(not args.json) as bar:
        task = bar.add_task(f"sitl {source}", total=1.0)
        rep = run_sitl(source, robot_type, args.duration, out, args.verbose,
                       progress_cb=lambda f: bar.update(task, completed=f),
                       estimator=estimator, world=args.world, on_substitutions=show,
                       live_port=live_port, circle=args.circle)
    emit({k: rep[k] for k in KEYS} | {"report": str(out / "report.md")}, args.json,
         title=f"sitl {source}")
    if not args.json:
        print(f"report: {out / 'report.md'} (json: {out / 'report.json'}, log: {out / 'run.mcap'})")
    if rep["outcome"] != "walked":
        print(f"rockwalk sitl: {rep['outcome_reason']}", file=sys.stderr)
    return 0 if rep["outcome"] in OK_OUTCOMES else 1
