"""Study files through the CLI: validation, expansion, stable ids (issue: study engine)."""

import json
import textwrap

import pytest
from typer.testing import CliRunner

from srfm_cli.cli import app
from srfm_cli.study import load_study

TINY = """
[study]
name = "tiny"
description = "two controllers, short runs"

[scenario]
t_end = 2.0
move = [0.0, 2.0]

[impact]
t = 1.0
duration = 0.1

[uncertainty]
delta = [-0.1, 0.0, 0.1]

[controllers.nmpc]
kind = "nmpc_lqr"
lqr = false

[controllers.smc]
kind = "smc_lqr"
lqr = false
"""


def write(tmp_path, text, name="study.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.fixture
def cli(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SRFM_RESULTS", raising=False)
    return CliRunner()


BAD = [
    ("[studyy]\nname = 'x'\n", "studyy: unknown table"),
    (TINY + "\n[impact]\n", "not a valid TOML file"),  # the table defined twice
    (TINY + "\n[sweep]\n'impact.mass' = []\n", 'sweep."impact.mass": expected a list of values, got an empty list'),
    (TINY.replace("duration = 0.1", "duration = 0.1\nmas = 2"), "impact.mas: unknown key"),
    (TINY.replace("t_end = 2.0", "t_end = 'long'"), "scenario.t_end: expected a number, got 'long'"),
    (TINY.replace("duration = 0.1", "duration = 0.1\nmass = -2.5"),
     "impact.mass: expected a positive number [kg], got -2.5"),
    (TINY.replace('kind = "smc_lqr"', 'kind = "smc"'), "controllers.smc.kind: expected one of"),
    (TINY.replace('kind = "smc_lqr"', 'kinds = "smc_lqr"'), "controllers.smc.kind: missing"),
    (TINY.replace("lqr = false\n\n[controllers.smc]", "lqr = false\nhorizn = 0.01\n\n[controllers.smc]"),
     "controllers.nmpc.horizn: unknown parameter of kind 'nmpc_lqr'"),
    (TINY.replace("delta = [-0.1, 0.0, 0.1]", "delta = { start = 0, stop = 1 }"),
     "uncertainty.delta: expected a list, {start, stop, num} or {samples, low, high, seed}"),
    (TINY.replace('name = "tiny"', 'name = "my study"'), "study.name: expected letters, digits"),
    (TINY.replace("[scenario]", "[robot]\nmodes = 4\n\n[scenario]"), "robot.modes: expected an integer 1, 2 or 3, got 4"),
    (TINY.replace("[scenario]", "[robot]\nmodes = 2.5\n\n[scenario]"), "robot.modes: expected an integer, got 2.5"),
    (TINY.replace("lqr = false\n\n[controllers.smc]", "lqr = 'no'\n\n[controllers.smc]"),
     "controllers.nmpc.lqr: expected true or false, got 'no'"),
    (TINY + "\n[sweep]\n'scenario.t_ende' = [1.0]\n", "unknown setting 't_ende' of [scenario]"),
]


@pytest.mark.parametrize("text, message", BAD)
def test_bad_study_is_one_clear_line_exit_2_and_writes_nothing(cli, tmp_path, text, message):
    path = write(tmp_path, text)
    for args in (["run", str(path)], ["validate", str(path)]):
        result = cli.invoke(app, args)
        assert result.exit_code == 2, result.output
        err = result.stderr.strip()
        assert err.startswith(f"srfm: {path}: ")
        assert message in err
        assert len(err.splitlines()) == 1 and "Traceback" not in result.output
    assert not (tmp_path / "results").exists()


def test_missing_file_is_named(cli, tmp_path):
    result = cli.invoke(app, ["run", str(tmp_path / "nope.toml")])
    assert result.exit_code == 2
    assert "nope.toml: cannot read the study file: no such file" in result.stderr
    assert not (tmp_path / "results").exists()


def test_validate_prints_the_grid(cli, tmp_path):
    path = write(tmp_path, TINY + "\n[sweep]\n'impact.mass' = [1.0, 2.5]\n")
    result = cli.invoke(app, ["validate", str(path)])
    assert result.exit_code == 0
    assert "12 runs" in result.output  # 2 controllers x 3 deltas x 2 masses
    study = load_study(path)
    lines = result.output.splitlines()
    assert any(line.split()[:5] == ["run_id", "controller", "kind", "delta", "impact.mass"] for line in lines)
    for r in study.runs:  # one row per run: id, controller, kind, delta, swept mass
        row = next(line.split() for line in lines if line.startswith(r.run_id))
        assert row[1:3] == [r.controller, r.kind] and float(row[3]) == r.delta
        assert float(row[4]) == r.sweep["impact.mass"]
    assert not (tmp_path / "results").exists()


def test_expansion_counts_and_controller_specific_sweeps(tmp_path):
    text = TINY + "\n[sweep]\n'impact.mass' = [1.0, 2.5]\n'controllers.nmpc.horizon' = [0.01, 0.02, 0.05]\n"
    study = load_study(write(tmp_path, text))
    per = {c: sum(r.controller == c for r in study.runs) for c in ("nmpc", "smc")}
    assert per == {"nmpc": 3 * 2 * 3, "smc": 3 * 2}
    horizons = {r.config.controller.horizon for r in study.runs if r.controller == "nmpc"}
    assert horizons == {0.01, 0.02, 0.05}
    assert {r.config.impact.mass for r in study.runs} == {1.0, 2.5}


def test_delta_grid_and_seeded_draws(tmp_path):
    grid = load_study(write(tmp_path, TINY.replace("delta = [-0.1, 0.0, 0.1]",
                                                   "delta = { start = -0.2, stop = 0.2, num = 21 }")))
    deltas = sorted({r.delta for r in grid.runs})
    assert len(deltas) == 21 and deltas[0] == -0.2 and deltas[10] == 0.0 and deltas[-1] == 0.2
    spec = "delta = { samples = 5, low = -0.2, high = 0.2, seed = 7 }"
    a = load_study(write(tmp_path, TINY.replace("delta = [-0.1, 0.0, 0.1]", spec), "a.toml"))
    b = load_study(write(tmp_path, TINY.replace("delta = [-0.1, 0.0, 0.1]", spec), "b.toml"))
    assert [r.delta for r in a.runs] == [r.delta for r in b.runs]
    assert all(-0.2 <= r.delta <= 0.2 for r in a.runs) and len({r.delta for r in a.runs}) == 5


def edit(text: str, old: str, new: str) -> str:
    """``text`` with ``old`` replaced, which must occur (an edit that does nothing tests nothing)."""
    assert old in text, old
    out = text.replace(old, new)
    assert out != text
    return out


def test_run_ids_are_stable_and_follow_the_configuration(tmp_path):
    a = load_study(write(tmp_path, TINY, "a.toml"))
    # the same configuration written differently: a comment, other spacing, keys in another order
    same = edit(edit(TINY, "[scenario]\nt_end = 2.0\nmove = [0.0, 2.0]", "# short runs\n[scenario]\nmove = [0.0,2.0]\n"
                     "t_end   = 2.0"), 'description = "two controllers, short runs"', "")
    b = load_study(write(tmp_path, same, "b.toml"))
    assert [r.run_id for r in a.runs] == [r.run_id for r in b.runs]
    assert len({r.run_id for r in a.runs}) == len(a.runs)
    # a default written out explicitly is the same run; a changed value is another
    c = load_study(write(tmp_path, edit(TINY, "duration = 0.1", "duration = 0.1\nmass = 2.5"), "c.toml"))
    assert [r.run_id for r in c.runs] == [r.run_id for r in a.runs]
    d = load_study(write(tmp_path, edit(TINY, "duration = 0.1", "duration = 0.1\nmass = 2.0"), "d.toml"))
    assert not {r.run_id for r in d.runs} & {r.run_id for r in a.runs}
    resolved = a.resolved_document()
    assert json.loads(json.dumps(resolved))["runs"][0]["run_id"] == a.runs[0].run_id
