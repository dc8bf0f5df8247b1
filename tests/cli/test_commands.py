"""Every `rockwalk` subcommand as a user calls it: its `--json` is one strict JSON object with
the keys its help documents, and a bad input exits 2 with one line on stderr, no traceback.
The commands that need running services get a real short run on a loopback router."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cli.main import build_parser, main, subcommands
from services.launcher import free_port

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "cli.main"]

# where each subcommand's normal path (its --json) is exercised in the default run; the bad
# inputs of every one are below (BAD)
CALLED_IN = {
    "objects": "here", "period": "here", "step": "here", "passive": "here", "check": "here",
    "predict": "here", "simulate": "here", "table": "here", "cables": "here",
    "surrogate": "here", "report": "here", "replay": "here", "service": "here",
    "launch": "here", "emulate px4": "here",
    "ctl": "tests/services/test_ctl.py (and `ctl alive` here)",
    "emulate ur": "tests/ur/test_ur_cli.py",
    "emulate-imu": "tests/can/test_cli.py", "imu-listen": "tests/can/test_cli.py",
    "sitl": "tests/services/test_sitl.py (marked sitl: the second run of `make test`)",
    "warmup": "tests/services/test_kernels.py",
}


def _reject(c: str):
    raise ValueError(f"not strict JSON: {c}")


def strict_json(text: str) -> dict:
    """One JSON object on one line, no NaN or Infinity."""
    assert text.endswith("\n") and text.count("\n") == 1, text[:500]
    obj = json.loads(text, parse_constant=_reject)
    assert isinstance(obj, dict)
    return obj


def documented_keys(*command: str) -> list[str]:
    """The keys the `--json` help of a (sub)subcommand promises."""
    p = build_parser()
    for name in command:
        sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
        p = sub.choices[name]
    h = next(a.help for a in p._actions if "--json" in a.option_strings)
    m = re.search(r"\(keys: ([^;)]*)", h)
    assert m, f"rockwalk {' '.join(command)} --json: the help names no keys"
    return [k.strip() for k in m.group(1).split(",")]


def json_of(capsys, *argv: str) -> dict:
    rc = main([*argv, "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    obj = strict_json(out)
    words = [a for a in argv if not a.startswith("-")][:2]
    cmd = words if words[:1] == ["emulate"] else words[:1]
    missing = set(documented_keys(*cmd)) - set(obj)
    assert not missing, f"{cmd}: documented keys missing from the output: {missing}"
    return obj


def test_every_subcommand_is_called_somewhere():
    names = {f"{k} {d}" if d else k for k, ds in subcommands().items() for d in (ds or [""])}
    assert names == set(CALLED_IN), "a subcommand without a test (or a stale entry)"
    bad = {" ".join(a[:2]) if a[0] == "emulate" else a[0] for a, _ in BAD}
    assert names <= bad, f"no bad-input case for {names - bad}"


def test_version_is_the_package_metadata():
    from importlib.metadata import version

    exe = os.path.join(os.path.dirname(sys.executable), "rockwalk")
    r = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == f"rockwalk {version('rockwalk')}"


def test_objects(capsys):
    d = json_of(capsys, "objects")
    large = d["objects"]["large-steel"]
    assert large["mass"] > 0 and large["apex_height"] > large["radius"] > 0


@pytest.mark.parametrize("argv", [
    ["period", "--object", "large-steel", "--nutation", "20", "--amplitude", "30",
     "--method", "quadrature"],
    ["step", "--object", "large-steel", "--nutation", "20", "--amplitude", "30"],
    ["check", "--object", "large-steel", "--nutation", "20"],
    ["predict", "--object", "large-steel", "--nutation", "20", "--amplitude", "30",
     "--loss", "0.04"],
    ["passive", "--object", "large-steel", "--nutation", "20", "--amplitude", "30",
     "--periods", "0.5"],
])
def test_physics_commands(capsys, argv):
    d = json_of(capsys, *argv)
    assert d["object"] == "large-steel" and d["nutation_deg"] == 20.0


def test_simulate_four_steps(capsys):
    """Four steps, the fewest the stride of G is measured over (two swing pairs)."""
    d = json_of(capsys, "simulate", "--steps", "4")
    assert d["steps"] == 4 and d["fell"] is False and d["net_forward_m"] > 0
    assert d["travel_heading_deg"] is not None


def test_table_rows_walk_next_to_the_paper(capsys):
    """Each row is a closed-loop run through simulate's own arguments (four steps here, the
    fewest the stride is measured over): no row
    falls or overshoots the asked amplitude, large-steel walks forward at it (the slimmer
    objects need more steps to settle; a stalled swing-up lowers the setpoint); the paper's
    figures beside."""
    from cli.commands.table import MOAI, PAPER, ROW_KEYS

    d = json_of(capsys, "table", "--steps", "4")
    rows = d["rows"]
    assert len(rows) == 10 and all(set(ROW_KEYS) <= set(r) for r in rows)
    for r in rows:
        asked = MOAI[2] if r["object"] == "moai" else 40.0
        assert not r["fell"] and r["steps"] == 4, r
        assert 0 < r["sim_amplitude_deg"] < asked + 5.0, r
        if r["object"] == "large-steel":
            assert r["sim_net_forward_m"] > 0 and abs(r["sim_amplitude_deg"] - asked) < 2, r
        paper = PAPER.get((r["object"], r["nutation_deg"]))
        assert r["paper_forward_per_step_cm"] == (paper[0] if paper else None)
    assert [f["nutation_deg"] for f in d["eq7_fit"]] == [20.0, 25.0, 30.0, 35.0]
    assert all(f["r2"] > 0.9 for f in d["eq7_fit"])  # eq. 7: energy affine in the tilt


def test_cables_formation_holds_c(capsys):
    d = json_of(capsys, "cables", "--robots", "3")
    assert len(d["robots"]) == 3 and d["residual_n"] < 1e-6
    assert d["min_tension_n"] >= 0.1 - 1e-9  # the default t_min


def test_surrogate_energy_grows_with_the_tilt(capsys):
    d = json_of(capsys, "surrogate", "--tilt-sweep", "0.02:0.06:2")
    assert d["energy_gain_j"][1] > d["energy_gain_j"][0] > 0


def test_report_figures_and_plots_from_a_log(capsys, run_log, tmp_path):
    d = json_of(capsys, "report", str(run_log.path), "--plots", str(tmp_path / "plots"))
    assert d["steps"] == run_log.n_steps
    # G's centroid over the first swing pair to the last: n - 3 steps along +y
    assert d["net_forward_m"] == pytest.approx((run_log.n_steps - 3) * run_log.step_m, rel=0.02)
    assert d["forward_per_step_m"] == pytest.approx(run_log.step_m, rel=0.02)
    assert d["travel_heading_deg"] == pytest.approx(90.0, abs=2.0)
    assert d["amplitude_deg_mean"] == pytest.approx(run_log.amplitude_deg)
    assert d["latency_ms_p50"] == pytest.approx(4.0, abs=0.01)
    assert sorted(Path(p).name for p in d["plots"]) == ["fig9a_path.png",
                                                        "fig9b_spin_nutation.png"]
    assert all(Path(p).stat().st_size > 10_000 for p in d["plots"])
    assert main(["report", str(run_log.path)]) == 0  # the table
    assert "forward_per_step_m" in capsys.readouterr().out


def test_replay_republishes_the_log_on_a_router(capsys, router, run_log):
    from services.bus import BusConfig, open_session

    got: list[str] = []
    s = open_session(BusConfig(mode="client", connect=[router]))
    sub = s.declare_subscriber("rw/**", lambda smp: got.append(str(smp.key_expr)))
    time.sleep(0.3)
    try:
        d = json_of(capsys, "replay", str(run_log.path), "--router", router, "--speed", "20")
        deadline = time.monotonic() + 5
        while len(got) < d["messages"] and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sub.undeclare()
        s.close()
    # the inputs only (sensors, robot states, sim truth), not the gait's events
    assert d["messages"] == 80 and d["topics"] == {"rw/1/sim/truth": 40,
                                                   "rw/1/robot/arm0/state": 40}
    assert len(got) == 80 and "rw/1/gait/event" not in got


def _deployment(tmp_path: Path, router: str, gait: str = "amplitude = 30.0") -> Path:
    p = tmp_path / "dep.toml"
    p.write_text(f'[bus]\nrouter = "{router}"\n[gait]\n{gait}\n'
                 '[services.router]\nkind = "router"\n[services.logger]\nkind = "logger"\n'
                 '[services.planner]\nkind = "planner"\nparams = { stale_s = 1.0 }\n')
    return p


def test_service_check(capsys, tmp_path):
    cfg = _deployment(tmp_path, "tcp/127.0.0.1:7447")
    d = json_of(capsys, "service", "planner", "--config", str(cfg), "--check")
    assert d["valid"] is True and d["kind"] == "planner" and d["backend"] == "gait"


def test_launch_runs_the_services_until_ctrl_c(tmp_path):
    """`launch` with a relative config path from another directory: the router and the logger
    come up (alive on the bus, `ctl alive`), Ctrl-C stops them in order and the log is
    written to --run-dir."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    _deployment(tmp_path, ep)
    proc = subprocess.Popen([*CLI, "launch", "dep.toml", "--only", "router", "logger",
                             "--run-dir", "out"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if "logger: ready" in line or not line:
                break
        assert any("logger: ready" in x for x in lines), "".join(lines)
        r = subprocess.run([*CLI, "ctl", "alive", "--router", ep, "--json"], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert {"router", "logger"} <= set(strict_json(r.stdout)["alive"])
    finally:
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, "".join(lines) + rest
    assert "stopping" in rest and "logger: stopped" in rest
    assert (tmp_path / "out" / "run.mcap").stat().st_size > 0


def test_emulate_px4_one_vehicle(capsys):
    d = json_of(capsys, "emulate", "px4", "--port", str(free_port()), "--duration", "0.5")
    assert d["device"] == "px4" and d["armed"] is False and d["position"][2] == 0.0


# one bad input per subcommand (and those of the issue): exit 2, one line on stderr naming
# the fix, nothing on stdout. {dir}: a directory, {file}: a file, {log}: a run's log,
# {cfg}: a deployment file with a misspelled [gait] key, {nothing}: a port nobody listens on
BAD = [
    (["objects", "--bogus"], "unrecognized arguments: --bogus"),
    (["period", "--object", "large-steel", "--nutation", "20", "--amplitude", "200"],
     "--amplitude: must be in (0, 180) deg, got 200"),
    (["step", "--object", "large-steel", "--nutation", "0", "--amplitude", "30"],
     "--nutation: must be in (0, 90) deg"),
    (["passive", "--object", "large-steel", "--nutation", "20", "--amplitude", "30",
      "--periods", "0"], "--periods: must be in (0, 10000]"),
    (["check", "--object", "{dir}", "--nutation", "20"], "is a directory"),
    (["predict", "--object", "large-steel", "--nutation", "20", "--amplitude", "30",
      "--loss", "1.5"], "--loss: must be in (0, 1)"),
    (["simulate", "--object", "{dir}", "--steps", "2"], "is a directory"),
    (["simulate", "--steps", "2", "--plots", "{file}"], "a file of that name exists"),
    (["table", "--steps", "3"], "--steps: must be in [4, 100000], got 3"),
    (["table", "--sitl", "--rows", "fig9c-21"], "argument --rows: invalid choice: 'fig9c-21'"),
    (["table", "--duration", "30"], "--duration is an option of `table --sitl`"),
    (["table", "--sitl", "--steps", "10"],
     "--steps is an option of the simulation table, not of --sitl"),
    (["cables", "--angle", "0"], "--angle: must be in (0, 180) deg, got 0"),
    (["cables", "--robots", "1000"], "--robots: must be in [1, 16]"),  # at parse time
    (["cables", "--object", "{dir}"], "is a directory"),
    (["surrogate", "--tilt-time", "0.5", "--accel-factor", "2"],
     "--accel-factor: not allowed with argument --tilt-time"),
    (["report", "{log}", "--plots", "{file}"], "a file of that name exists"),
    (["report", "{dir}"], "is a directory"),
    (["replay", "{file}"], "is not an MCAP file"),
    (["ctl", "status", "--router", "{nothing}"], "no zenoh router at tcp/127.0.0.1:"),
    (["ctl", "heading", "north"], "heading must be a number"),
    (["launch", "{cfg}"], "[gait] has no key 'amplitud' (did you mean 'amplitude'?)"),
    (["service", "planner", "--config", "{cfg}", "--check"],
     "[gait] has no key 'amplitud' (did you mean 'amplitude'?)"),
    (["emulate", "px4", "--sysid", "0"], "--sysid: must be in [1, 254]"),
    (["emulate", "ur", "--unlock-delay", "-1"], "--unlock-delay: must be >= 0 s"),
    (["emulate-imu", "--port", "99999"], "--port must be in 0..65535"),
    (["imu-listen", "--interface", "bogus", "--duration", "600"],
     "'bogus' is not a python-can interface"),
    (["sitl", "--duration", "0"], "--duration: must be in (0, 86400] s"),
    (["sitl", "--live-port", "70000"], "--live-port: must be in [0, 65535], got 70000"),
    (["sitl", "--circle", "0"], "--circle: must be in (0, 100) m"),
    (["sitl", "--circle", "-0.6"], "--circle: must be in (0, 100) m"),
    (["sitl", "--live-port", "http"], "--live-port: expected an integer, got 'http'"),
    (["warmup", "/nonexistent/d.toml"], "no such deployment file: /nonexistent/d.toml"),
]


@pytest.fixture
def bad_argv(tmp_path, run_log):
    d = tmp_path / "adir"
    d.mkdir()
    f = tmp_path / "afile.png"
    f.write_text("not a directory")
    cfg = _deployment(tmp_path, "tcp/127.0.0.1:7447", gait="amplitud = 30.0")
    subs = {"{dir}": str(d), "{file}": str(f), "{log}": str(run_log.path), "{cfg}": str(cfg),
            "{nothing}": f"tcp/127.0.0.1:{free_port()}"}
    return lambda argv: [subs.get(a, a) for a in argv]


# run as their own process (the others through the CLI's main, in this process): those that
# would hang or print from inside a library if they regressed
OWN_PROCESS = {"check", "ctl", "imu-listen", "emulate-imu", "sitl"}


@pytest.mark.parametrize("argv, msg", BAD, ids=[" ".join(a[:3]) for a, _ in BAD])
def test_bad_input_is_one_line_and_exit_2(capfd, bad_argv, argv, msg):
    if argv[0] in OWN_PROCESS:
        r = subprocess.run([*CLI, *bad_argv(argv)], cwd=ROOT, capture_output=True, text=True,
                           timeout=60)
        rc, out, err = r.returncode, r.stdout, r.stderr
    else:
        rc = main(bad_argv(argv))
        out, err = capfd.readouterr()
    assert rc == 2, err
    assert out == "" and "Traceback" not in err
    assert err.count("\n") == 1 and msg in err, err
    assert err.startswith("rockwalk")
    assert ".rs:" not in err  # nothing from inside zenoh


@pytest.mark.parametrize("exc", [TimeoutError(), OSError()], ids=["timeout", "oserror"])
def test_an_error_without_a_message_is_named(capfd, monkeypatch, exc):
    """A timeout from a future has no text: the line names the error instead of ending bare."""
    def boom(args):
        raise exc

    parser = build_parser()
    monkeypatch.setattr("cli.main.build_parser", lambda: parser)
    for a in parser._actions:
        if a.__class__.__name__ == "_SubParsersAction":
            a.choices["objects"].set_defaults(func=boom)
    assert main(["objects"]) == 2
    err = capfd.readouterr().err
    assert err == f"rockwalk objects: error: {type(exc).__name__}\n"


def test_a_deployment_error_names_the_file(bad_argv):
    r = subprocess.run([*CLI, *bad_argv(["service", "planner", "--config", "{cfg}"])],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "dep.toml: [gait] has no key 'amplitud'" in r.stderr
    assert "TypeError" not in r.stderr  # the service itself, at its start


def _all_parsers():
    """(name, parser) of the top level and every (sub)subcommand."""
    out = [("rockwalk", build_parser())]
    i = 0
    while i < len(out):
        name, p = out[i]
        for a in p._actions:
            if a.__class__.__name__ == "_SubParsersAction":
                out += [(f"{name} {n}", sp) for n, sp in a.choices.items()]
        i += 1
    return out


def test_help_says_unit_range_and_default_the_same_way():
    from cli.common import METAVARS, SETTINGS, HelpFormatter, Range

    for name, p in _all_parsers():
        fmt = p.formatter_class(prog=p.prog)
        assert isinstance(fmt, HelpFormatter), name
        for a in p._actions:
            if a.__class__.__name__ in ("_HelpAction", "_VersionAction", "_SubParsersAction"):
                continue
            what = f"{name} {'/'.join(a.option_strings) or a.dest}"
            assert a.help, f"{what}: no help"
            h = fmt._get_help_string(a)
            if a.default not in (None, False, [], "") and a.option_strings:
                assert "(default: " in h, f"{what}: the help does not show the default"
            if isinstance(a.type, Range):
                assert a.type.words() in h, f"{what}: the help does not show the range"
                if a.type.unit in METAVARS:
                    assert a.metavar == METAVARS[a.type.unit], what
            if a.option_strings and re.search(r"\bdeg\b", h) and a.nargs is None \
                    and a.type in (float, int) or isinstance(a.type, Range) and \
                    a.type.unit == "deg":
                assert a.metavar == "DEG", f"{what}: an angle's metavar is DEG"
            if "--setting" in a.option_strings:
                assert tuple(a.choices) == SETTINGS, what


def test_a_range_is_checked_on_both_sides():
    from cli.common import Range

    r = Range(0.0, 75.0, "deg")
    assert r("40") == 40.0
    for bad in ("0", "75", "nan", "inf", "-1e-9", "x"):
        with pytest.raises(Exception):  # noqa: B017 - argparse.ArgumentTypeError
            r(bad)
    assert Range(2, None, lo_in=True, integer=True)("2") == 2
    assert math.isfinite(Range()("1e300"))
