"""Bad input as a user writes it: a corpus of wrong study files, each refused in one line that
names the key, and a seeded fuzz of hostile values over every key, which are either refused
the same way or run to a status that says what happened (never a traceback, never "error")."""

import random

import pytest
from typer.testing import CliRunner

from srfm_cli.cli import app
from srfm_cli.controllers import REGISTRY
from srfm_cli.errors import StudyError
from srfm_cli.simulate import simulate
from srfm_cli.study import _IMPACT_KEYS, _ROBOT_KEYS, _SCENARIO_KEYS, _controller_keys, load_study

cli = CliRunner()

SHORT = """[study]
name = "bad"
[scenario]
t_end = 1.0
move = [0.0, 1.0]
record_dt = 0.05
max_steps = 20000
[impact]
t = 0.5
duration = 0.1
[controllers.c]
kind = "{kind}"
"""

# (a study file's extra lines, the start of the one line it must be refused with after "srfm: FILE: ")
CORPUS = [
    ("[robot]\nEI1 = 1e-320\n", "robot.EI1: expected stiffness in [1e-06, 1e+09] N m^2"),
    ("[robot]\nmb = 1e308\n", "robot.mb: expected mass in [1e-09, 1e+09] kg"),
    ("[robot]\nL2 = 5e-324\n", "robot.L2: expected length in [0.001, 1000] m"),
    ("[robot]\nmodes = 4\n", "robot.modes: expected an integer 1, 2 or 3"),
    ("[robot]\nIb = nan\n", "robot.Ib: expected a finite number"),
    ("[robot]\nmb = \"ten\"\n", "robot.mb: expected a number, got 'ten'"),
    ("[uncertainty]\ndelta = [0.0, 1e9]\n", "uncertainty.delta: delta = 1e+09 takes the plant out of the model's range"),
    ("[uncertainty]\ndelta = -1.5\n", "uncertainty.delta: expected values > -1"),
    ("[controllers.c]\nkind = \"nmpc_lqr\"\nref_base = 5e-324\n", "controllers.c.ref_base: expected a tolerance"),
    ("[controllers.c]\nkind = \"nmpc_lqr\"\nlqr_update = 1e-300\n", "controllers.c.lqr_update: expected 0 (no update)"),
    ("[controllers.c]\nkind = \"smc_lqr\"\ncontrol_period = 1e-300\n", "controllers.c.control_period: expected 0"),
    ("[controllers.c]\nkind = \"no_such\"\n", "controllers.c.kind: expected one of"),
    ("[controllers.c]\nkind = []\n", "controllers.c.kind: expected a string"),
    ("[uncertainty]\ndelta = {samples = 3, low = -0.2, high = 0.2, seed = -1}\n",
     "uncertainty.delta.seed: expected a non-negative integer"),
    ("[uncertainty]\ndelta = {start = -0.2, stop = 0.2, num = 9223372036854775807}\n",
     "uncertainty.delta.num: expected an integer in [1, 1,000,000]"),
    ("[uncertainty]\ndelta = {start = -0.2, stop = 0.2, num = 1000000}\n[sweep]\n'impact.mass' = "
     + str([1.0 + i for i in range(11)]) + "\n", "sweep: the study expands to 11,000,000 runs, more than 10,000,000"),
]


def _study(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(("extra", "message"), CORPUS)
def test_a_bad_study_is_refused_in_one_line_naming_the_key(tmp_path, extra, message):
    base = SHORT.format(kind="nmpc_lqr")
    if extra.startswith("[controllers.c]"):
        base = base[: base.index("[controllers.c]")]
    path = _study(tmp_path, base + extra)
    r = cli.invoke(app, ["validate", str(path)])
    assert r.exit_code == 2 and not r.stdout, r.output
    assert r.stderr.startswith(f"srfm: {path}: {message}") and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_the_scenario_refuses_more_records_than_it_can_hold_and_a_folded_arm(tmp_path):
    for line, message in (("t_end = 1e308\n", "scenario.record_dt: expected at most 1,000,000 records"),
                          ("goal_end_effector = [0.6924, -0.1132]\n", "scenario.goal_end_effector: end-effector "
                           "(0.6924, -0.1132) m needs a straight or folded arm")):
        text = SHORT.format(kind="nmpc_lqr").replace("t_end = 1.0\n", "t_end = 12.0\n").replace("[scenario]\n",
                                                                                             f"[scenario]\n{line}")
        if line.startswith("t_end"):
            text = text.replace("t_end = 12.0\n", "")
        r = cli.invoke(app, ["validate", str(_study(tmp_path, text))])
        assert r.exit_code == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


HOSTILE = ["0", "-0.0", "-1", "1e-320", "5e-324", "1e-30", "1e30", "1e308", "9223372036854775807", "nan", "inf",
           "-inf", '"x"', "true", "[]", "[1, 2, 3]", "[1e308, -1e308]", "[nan, 1]", "0.5", "2", "{a = 1}"]


def _keys(kind):
    sections = [("robot", _ROBOT_KEYS), ("scenario", _SCENARIO_KEYS), ("impact", _IMPACT_KEYS)]
    keys = [(s, k) for s, table in sections for k in table]
    return keys + [("controllers.c", k) for k in _controller_keys(REGISTRY[kind])] + [("uncertainty", "delta")]


def _with(text, section, key, value):
    if section == "controllers.c":
        return text + f"{key} = {value}\n"
    if f"[{section}]\n" in text:
        return text.replace(f"[{section}]\n", f"[{section}]\n{key} = {value}\n", 1)
    return text + f"[{section}]\n{key} = {value}\n"


@pytest.mark.parametrize("kind", ["nmpc_lqr", "smc_lqr", "pd"])
def test_hostile_values_are_refused_or_run_to_a_status_never_an_error(tmp_path, kind):
    # three seeded hostile values for every key of the study file (a key given twice is a TOML
    # error, refused too): a refusal is one line naming the key; whatever passes runs to ok,
    # failed, diverged or stiff, each with its reason
    rng = random.Random(f"hostile-{kind}")
    path = tmp_path / "h.toml"
    refused = ran = 0
    for section, key in _keys(kind):
        for value in rng.sample(HOSTILE, 3):
            path.write_text(_with(SHORT.format(kind=kind), section, key, value))
            try:
                study = load_study(path)
            except StudyError as exc:
                text = str(exc)
                assert "\n" not in text and text.startswith(f"{path}: "), (section, key, value, text)
                refused += 1
                continue
            for run in study.runs:
                result = simulate(run.config)
                assert result.status in {"ok", "failed", "diverged", "stiff"}, (section, key, value, result.reason)
                assert result.status == "ok" or result.reason, (section, key, value)
                ran += 1
    assert refused > 50 and ran > 20, (refused, ran)  # both paths are exercised
