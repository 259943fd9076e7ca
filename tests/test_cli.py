"""The command line as a user meets it: simulate, poles, --version, --help, results roots."""

import re
import subprocess
import sys
import textwrap

import pandas as pd
import pytest
from typer.testing import CliRunner

from srfm_cli import __version__
from srfm_cli.cli import app
from srfm_cli.runner import run_study
from srfm_cli.study import load_study

from .test_runner import tiny_study

cli = CliRunner()


def test_version():
    r = cli.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"srfm {__version__}"


CONSOLE = textwrap.dedent("""
    import atexit, sys, threading, time
    from srfm_cli.cli import console

    class Teardown:  # freed by Python's end of the process only
        def __del__(self):
            sys.__stderr__.write("torn down\\n")

    kept = Teardown()
    atexit.register(lambda: print("atexit ran", flush=True))
    if sys.argv[1] == "thread":  # a thread that is not a daemon, still working when the command ends
        threading.Thread(target=lambda: (time.sleep(0.5), print("thread done", flush=True))).start()
        sys.argv[1:] = ["--version"]
    if sys.argv[1] == "profiled":  # (as under python -m cProfile, which writes its output after)
        def hook(frame, event, arg):
            if event == "return" and frame.f_code.co_name == "console":
                sys.__stderr__.write("console returned\\n")
        sys.setprofile(hook)
        sys.argv[1:] = ["--version"]
    print("buffered", end=" ")  # (flushed at the end)
    sys.argv = ["srfm", *sys.argv[1:]]
    console()
""")


@pytest.mark.parametrize("args, code, out, err, teardown", [
    (["--version"], 0, f"buffered srfm {__version__}\natexit ran", "", False),
    (["list", "--results", "/nonexistent/results"], 0,
     "buffered no studies in /nonexistent/results (no such folder)\natexit ran", "", False),
    (["validate", "/nonexistent/study.toml"], 2, "buffered atexit ran", "srfm: ", False),
    (["thread"], 0, f"buffered srfm {__version__}\nthread done\natexit ran", "", False),  # (joined first)
    (["profiled"], 0, f"buffered srfm {__version__}\natexit ran", "console returned", None),
])
def test_the_srfm_command_ends_without_pythons_teardown_once_its_work_is_done(args, code, out, err, teardown):
    # Python's end of a process (every module's objects freed) took 0.13-0.16 s of every `srfm`
    # command; `srfm` ends with its code once the atexit functions ran and stdout is flushed, so
    # an object freed only by that end is never freed. A thread that is not a daemon and is still
    # alive is joined first, as Python joins it; under a profiler the end is Python's usual one
    r = subprocess.run([sys.executable, "-c", CONSOLE, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == code, r
    assert r.stdout.strip() == out, r.stdout
    assert r.stderr.startswith(err) and teardown in (None, "torn down" in r.stderr), r.stderr


def test_python_m_srfm_cli_ends_fast_and_under_cprofile_the_profile_is_written(tmp_path):
    # `python -m srfm_cli` is srfm run as the program: the fast end. Under `python -m cProfile -o`
    # (which writes the profile after the command returns; from Python 3.12 it is seen only by
    # the stack of callers, not by sys.getprofile) Python's usual end: the profile is written
    import os

    (tmp_path / "sitecustomize.py").write_text(  # (an object only Python's teardown frees)
        "import sys\n\n\nclass _Teardown:\n    def __del__(self):\n        sys.__stderr__.write('torn down\\n')"
        "\n\n\nkept = _Teardown()\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *filter(None, [os.environ.get("PYTHONPATH")])])}
    fast = subprocess.run([sys.executable, "-m", "srfm_cli", "--version"], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=120)
    assert fast.returncode == 0 and fast.stdout.strip() == f"srfm {__version__}" and "torn down" not in fast.stderr
    profiled = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(tmp_path / "out.prof"), "-m", "srfm_cli",
                               "--version"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert profiled.returncode == 0 and "torn down" in profiled.stderr, profiled
    assert (tmp_path / "out.prof").stat().st_size > 1000


@pytest.mark.parametrize("command", ["run", "report", "validate", "list", "simulate", "poles"])
def test_every_command_has_help_with_an_example(command):
    r = cli.invoke(app, [command, "--help"])
    assert r.exit_code == 0 and "Example: srfm" in r.output


def test_simulate_prints_the_run_and_exits_by_its_status():
    r = cli.invoke(app, ["simulate", "smc_lqr", "--t-end", "8"])
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0] == "controller smc_lqr (slow model coupled, fast part reference), delta = 0"
    assert lines[1] == "status: ok"
    rows = {line.split()[0]: line.split()[2:] for line in lines if line.startswith("  e_") or line.startswith("  u")}
    assert set(rows) == {"e_xb", "e_yb", "e_theta0", "e_xe", "e_ye", "e_xe_actual", "e_ye_actual", "u1_tip", "u2_tip"}
    assert all(len(v) == 3 and all(re.fullmatch(r"\d\.\d{3}e[+-]\d\d", x) for x in v) for v in rows.values())
    assert "physics audit: energy balance" in r.output
    # a run that does not finish ok exits 1 and says why
    bad = cli.invoke(app, ["simulate", "nmpc_lqr", "--fast", "paper", "--method", "dop853", "--t-end", "6"])
    assert bad.exit_code == 1 and "status: stiff - t = " in bad.stdout
    # what a study file is refused for, srfm simulate refuses too: exit 2, one line naming the option
    for argv, text in ((["--t-end", "4"], "impact.t (5 s; see --t-end): expected an impact before scenario.t_end = 4 s"),
                       (["--t-end", "5.2"], "impact.duration (0.3 s; see --t-end): the blackout lasts to t = 5.3 s"),
                       (["--delta", "-1.5"], "--delta: expected values > -1 (masses scale by 1 + delta), got -1.5"),
                       (["--delta", "nan"], "--delta: expected a finite number, got nan"),
                       (["--method", "bogus"], "--method: expected one of auto, dop853, dopri5, radau, got 'bogus'"),
                       (["--control-period", "1e-300"], "--control-period: expected 0 (continuous) or a hold period"),
                       (["--t-end", "1e308"], "--t-end: expected at most 1,000,000 records")):
        refused = cli.invoke(app, ["simulate", "smc_lqr", *argv])
        assert refused.exit_code == 2 and refused.stderr.strip().startswith(f"srfm: {text}"), (argv, refused.stderr)
        assert len(refused.stderr.strip().splitlines()) == 1 and not refused.stdout
    # bad input: one line, exit 2
    wrong = cli.invoke(app, ["simulate", "nmpc_lqr", "--slow-model", "exact"])
    assert wrong.exit_code == 2 and wrong.stderr.strip() == "srfm: --slow-model: expected 'coupled' or 'rigid', got 'exact'"


def test_poles_prints_each_controller_before_and_after_the_capture(tmp_path):
    path = tiny_study(tmp_path)
    path.write_text(path.read_text().replace("lqr = false", "lqr = true"))
    r = cli.invoke(app, ["poles", str(path)])
    assert r.exit_code == 0, r.output
    out = r.output
    assert "linearised at delta = 0" in out
    assert out.count("before capture: stable") == 2 and out.count("after capture: stable") == 2
    pairs = re.findall(r"(\d+\.?\d*)/(-?\d\.\d{3})", out)  # a growing pair prints a negative ratio
    # every flexible pair damped (the defaults leave the 15-16 rad/s mode at zeta 0.015-0.03)
    assert len(pairs) >= 8 and all(float(z) >= 0.01 for _, z in pairs), pairs


def test_results_option_overrides_the_environment(tmp_path, monkeypatch):
    env_root, opt_root = tmp_path / "env", tmp_path / "opt"
    monkeypatch.setenv("SRFM_RESULTS", str(env_root))
    path = tiny_study(tmp_path)
    r = cli.invoke(app, ["run", str(path), "--results", str(opt_root), "-q", "-j", "1"])
    assert r.exit_code == 0, r.output
    assert (opt_root / "tiny" / "runs.parquet").exists() and not env_root.exists()
    r = cli.invoke(app, ["list"])  # the environment's root: none there yet
    assert r.output.strip() == f"no studies in {env_root} (no such folder)"
    env_root.mkdir()
    assert cli.invoke(app, ["list"]).output.strip() == f"no studies in {env_root}"  # (there, and empty)


def test_report_of_several_folders(tmp_path):
    root = tmp_path / "r"
    for name in ("one", "two"):
        run_study(load_study(tiny_study(tmp_path, name=name)), root, jobs=1, progress=False)
    r = cli.invoke(app, ["report", str(root / "one"), str(root / "two"), "-q"])
    assert r.exit_code == 0, r.output
    for name in ("one", "two"):
        assert f"{root / name}: report in {root / name / 'report' / 'report.md'}" in r.output
        assert len(pd.read_csv(root / name / "report" / "tables" / "summary.csv"))


def test_a_folder_that_is_no_study_is_named_as_such(tmp_path):
    # animate and simulate --run on a folder without a study: "not a study folder", not "no run"
    for argv in (["animate", str(tmp_path / "nope"), "0123456789abcdef"],
                 ["simulate", "--run", str(tmp_path / "nope"), "0123456789abcdef"]):
        r = cli.invoke(app, argv)
        assert r.exit_code == 2 and "not a study folder" in r.stderr and "no run '" not in r.stderr, (argv, r.stderr)


def test_simulate_names_the_known_kinds_without_listing_them_in_its_help():
    # the kinds come from the registry: an unknown one is refused with the list of known ones
    from srfm_cli.controllers import REGISTRY

    r = cli.invoke(app, ["simulate", "no_such_kind"])
    assert r.exit_code == 2 and all(kind in r.stderr for kind in REGISTRY), r.stderr
    assert "nmpc_lqr, smc_lqr, pd or none" not in cli.invoke(app, ["simulate", "--help"]).output
