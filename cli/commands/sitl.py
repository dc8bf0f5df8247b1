"""`rockwalk sitl --setting S [--robot-type sim] --duration SECONDS --out DIR`: the whole system
as separate processes over a real zenoh router: launch the SITL deployment of S, start the
gait, walk, stop, and write DIR/run.mcap, DIR/report.json, DIR/report.md and the plots."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from cli.common import CliError, add_json_flag, emit

CONFIGS = Path(__file__).resolve().parent.parent.parent / "services" / "configs"
# the robots a setting is made for: `--robot-type auto` flies or drives these (through their
# device emulators, the <setting>-<type> deployment); `sim` is the emulator-free robot
HARDWARE = {"single-arm-caging": "ur", "dual-arm-cable": "ur",
            "single-quad-caging": "px4", "dual-quad-cable": "px4"}


def register(sub) -> None:
    p = sub.add_parser("sitl", help="run a SITL walk end to end and report it")
    p.add_argument("--setting", default="single-arm-caging",
                   help="single-arm-caging (default), single-quad-caging, dual-arm-cable, "
                        "dual-quad-cable, or a deployment TOML file")
    p.add_argument("--robot-type", default="auto",
                   help="auto (default: the setting's own robots, ur for the arm settings and "
                        "px4 for the quadrotor settings; a TOML file as it is written), sim "
                        "(the emulator-free robot), ur (UR10 arms through ur_rtde against the "
                        "UR controller emulator) or px4 (quadrotors through MAVSDK against the "
                        "PX4 emulator); ur/px4 use the setting's <setting>-<type> deployment")
    p.add_argument("--duration", type=float, default=90.0,
                   help="seconds of walking after the start command (default 90)")
    p.add_argument("--out", default="runs/sitl", help="run directory (default runs/sitl)")
    p.add_argument("--verbose", action="store_true", help="also print the services' log")
    add_json_flag(p)
    p.set_defaults(func=run)


def config_for(setting: str) -> Path:
    p = Path(setting)
    if p.suffix == ".toml":
        if not p.is_file():
            raise CliError(f"deployment file {p} does not exist")
        return p
    p = CONFIGS / f"{setting}.toml"
    if not p.is_file():
        have = ", ".join(sorted(f.stem for f in CONFIGS.glob("*.toml")))
        raise CliError(f"no SITL config for setting '{setting}'; have: {have}")
    return p


def deployment_for(setting: str, robot_type: str | None) -> tuple[Path, str | None]:
    """The deployment file a SITL run of `setting` starts from, and the robot type to give
    every robot (None: as the file says). `auto`: the setting's own robots (HARDWARE)."""
    src = config_for(setting)
    if robot_type == "auto":
        robot_type = HARDWARE.get(src.stem) if src.parent == CONFIGS else None
    variant = CONFIGS / f"{src.stem}-{robot_type}.toml"
    if robot_type and robot_type != "sim" and src.parent == CONFIGS and variant.is_file():
        src = variant  # the setting's deployment for this robot type (host, base pose, tcp)
    return src, robot_type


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
    from services.bus import call
    from services.messages import Keys

    deadline = time.monotonic() + timeout
    last = "no answer"
    while time.monotonic() < deadline:
        try:
            ans = call(session, Keys.ctl("planner", "status"), {}, timeout=1.0)
            if ans.get("ok"):
                return ans
            last = ans.get("error", str(ans))
        except (TimeoutError, RuntimeError) as e:
            last = str(e)
        time.sleep(0.3)
    raise CliError(f"the planner was not ready within {timeout:.0f} s: {last}")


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
             progress_cb=None) -> dict:
    """Run one SITL walk; returns the report (also written to out/). `kill`: (seconds after
    the start command, service) pairs to SIGKILL mid-run (fault injection)."""
    from services.bus import BusConfig, call, open_session
    from services.config import ConfigError, load_deployment, with_robot_type
    from services.launcher import Launcher, free_port
    from services.messages import Keys

    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("run*.mcap"):
        old.unlink()
    for old in [*out.glob("run.[0-9][0-9][0-9].mcap"), *out.glob("robot-*.json"),
                *out.glob("sim-world.json"), *out.glob("ur-emulators.ready"),
                *out.glob("px4-emulators.json"), *out.glob("px4-faults.json")]:
        old.unlink()
    src, robot_type = deployment_for(setting, robot_type)
    text = src.read_text()
    if robot_type:
        text = with_robot_type(text, robot_type)
    cfg = out / "deployment.toml"
    cfg.write_text(text)
    router = f"tcp/127.0.0.1:{free_port()}"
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
    t_start = time.monotonic()
    try:
        launcher.start()
        session = open_session(BusConfig(mode="client", connect=[router]), timeout=20.0)
        try:
            wait_planner(session, 90.0)
            arms = [s.name for s in dep.services.values()
                    if s.kind == "robot" and s.robot_type != "sim"]
            if arms:  # real-arm backends move to the start first (prepare)
                wait_robots(session, arms, 180.0)
                wait_robots_ok(session, [s.robot_id for s in dep.robots()
                                         if s.robot_type != "sim"], 30.0)
            flying = any(s.robot_type == "px4" for s in dep.robots())
            answers["start"] = call(session, Keys.ctl("planner", "start"), {})
            if not answers["start"].get("ok"):
                raise CliError(f"the planner refused start: {answers['start']}")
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
                answers["stop"] = call(session, Keys.ctl("planner", "stop"), {})
                for _ in range(60):  # let STOP and RAISE finish
                    st = call(session, Keys.ctl("planner", "status"), {}, timeout=1.0)
                    if st.get("phase") in ("IDLE", "ABORT"):
                        break
                    time.sleep(0.5)
                if flying:  # px4: slacken the cables and land (planner.flight), then disarm
                    for _ in range(60):
                        st = call(session, Keys.ctl("planner", "status"), {}, timeout=1.0)
                        if (st.get("flight") or {}).get("phase") == "DONE":
                            break
                        time.sleep(0.5)
                    time.sleep(8.0)  # the descent (~3 s) and PX4's auto-disarm (2 s)
                answers["status"] = st
            except (TimeoutError, RuntimeError) as e:
                answers["stop_error"] = str(e)
        finally:
            session.close()
    finally:
        launcher.stop()
        tee.close()
    from analysis.report import analyse, markdown, plots

    log = out / "run.mcap"
    if not log.is_file():
        raise CliError(f"no log was written ({log}); see {out / 'launch.log'}")
    rep = analyse(log)
    figs = plots(log, out)
    rep["plots"] = [Path(f).name for f in figs]
    rep["setting"] = dep.deployment.setting
    rep["robot_type"] = robot_type or "as configured"
    for s in dep.robots():
        rb = rep["robots"].setdefault(s.robot_id, {})
        rb["type"] = s.robot_type
        if s.robot_type == "ur":
            rb["model"] = str(s.params.backend.get("model", "ur10"))
            rb["host"] = str(s.params.backend.get("host", "127.0.0.1"))
    rep["wall_s"] = time.monotonic() - t_start
    rep["restarts"] = {p.name: p.restarts for p in launcher.procs}
    rep["commands"] = {k: v for k, v in answers.items() if k != "status"}
    (out / "report.json").write_text(json.dumps(_clean(rep), indent=1) + "\n")
    (out / "report.md").write_text(markdown(rep, figs))
    return rep


def _check_ur_ports(dep) -> None:
    """A clear error before launching if the UR emulators could not get their ports."""
    import fcntl

    from sim.ur_emulator.ports import UR_LOCK, take_ur_lock, ur_ports_busy

    hosts = [str(s.params.backend.get("host", "127.0.0.1")) for s in dep.robots()
             if s.robot_type == "ur"]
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
    from analysis.report import KEYS
    from cli.common import progress

    if not args.duration > 0:
        raise CliError("--duration must be > 0 s")
    out = Path(args.out)
    with progress(not args.json) as bar:
        task = bar.add_task(f"sitl {args.setting}", total=1.0)
        rep = run_sitl(args.setting, args.robot_type, args.duration, out, args.verbose,
                       progress_cb=lambda f: bar.update(task, completed=f))
    emit({k: rep[k] for k in KEYS} | {"report": str(out / "report.md")}, args.json,
         title=f"sitl {args.setting}")
    if not args.json:
        print(f"report: {out / 'report.md'} (json: {out / 'report.json'}, log: {out / 'run.mcap'})")
    return 0
