"""Plug-in controllers (``kind = "FILE.py:CLASS"``) as a user meets them: every mistake in a
plug-in is refused in one line by validate and run before anything is written; the plug-in path
is the built-in path bit for bit, on threads and on loky workers alike; a plug-in's content (not
its place) is part of its runs; a worker without the file, or with another version of it, names
it; nothing in a study file writes outside the results root; the compiled kernels are found from
a checkout at another path."""

import inspect
import json
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import srfm_cli
from srfm_cli.cli import app
from srfm_cli.controllers import REGISTRY, make_controller
from srfm_cli.controllers import pd as builtin_pd
from srfm_cli.controllers.api import LAW_ARGUMENTS
from srfm_cli.controllers.plugins import controller_class
from srfm_cli.errors import ParameterError, StudyError
from srfm_cli.params import ImpactParams, ScenarioParams
from srfm_cli.runner import run_study
from srfm_cli.simulate import RunConfig, simulate
from srfm_cli.store import BATCH_COLUMN, LOCATION, StudyStore
from srfm_cli.study import config_from_resolved, load_study

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "controllers"
cli = CliRunner()

# a small, valid plug-in: two numbers and a list as the law's parameters, and its own check
LAW_BODY = """\
    for i in range(5):
        tau[i] = -prm[0] * e[i] - prm[1] * ed[i]
    return True
"""
PLUGIN = f"""\
import math
from dataclasses import dataclass

from srfm_cli.api import Composite, law


@law
def damped({", ".join(LAW_ARGUMENTS)}):
{LAW_BODY}

@dataclass(frozen=True)
class Damped(Composite):
    kp: float = 100.0
    kd: float = 20.0
    weights: tuple[float, float, float] = (1.0, 2.0, 3.0)
    lqr: bool = False
    law = damped

    def validate(self):
        if self.kp < 0:
            raise ValueError(f"kp: expected a non-negative gain, got {{self.kp!r}}")
"""
ARGS = ", ".join(LAW_ARGUMENTS)
STUDY = """\
[study]
name = "plug"

[scenario]
t_end = 1.0
move = [0.0, 1.0]
record_dt = 0.05

[impact]
enabled = false

[controllers.c]
kind = "KIND"
"""


@pytest.fixture(scope="module", autouse=True)
def compiled():
    """The kernels compiled (or found in the cache) before the command line is invoked, so that its
    once-per-installation notice is no line of what these tests read."""
    from srfm_cli.simulate import ensure_compiled

    ensure_compiled()


def with_body(body: str, plugin: str = PLUGIN) -> str:
    """The plug-in with another law body (written unindented)."""
    assert LAW_BODY in plugin
    return plugin.replace(LAW_BODY, textwrap.indent(textwrap.dedent(body), "    "))


def write_case(folder: Path, plugin: str | None = PLUGIN, kind: str = "law.py:Damped", extra: str = "") -> Path:
    if plugin is not None:
        (folder / "law.py").write_text(plugin)
    study = folder / "study.toml"
    study.write_text(STUDY.replace("KIND", kind) + extra)
    return study


IMPORT_ERROR = PLUGIN + '\nraise RuntimeError("not today")\n'
IMPORT_LINE = IMPORT_ERROR.splitlines().index('raise RuntimeError("not today")') + 1
FEW_ARGS = PLUGIN.replace(f"def damped({ARGS}):", "def damped(t, q, qd, tau):")
DECORATOR_LINE = PLUGIN.splitlines().index("@law") + 1
KINDS = f"one of {', '.join(sorted(REGISTRY))} or a plug-in \"FILE.py:CLASS\""
NINETEEN = f"expected a function of the 19 arguments ({ARGS}), got 4 (t, q, qd, tau)"
NO_COMPILE = f"controllers.c.kind: law.py:Damped: law: damped does not compile as a law of the signature bool({ARGS}): "

# (id, plug-in file text or None (no file), kind, extra study lines, the message after "srfm: STUDY: ":
# the whole line, or "HEAD<...>TAIL" for its start and end); {dir} is the study's folder, resolved
CASES = [
    ("missing-file", None, "absent.py:Damped", "", "controllers.c.kind: plug-in file {dir}/absent.py not found"),
    ("no-such-class", PLUGIN, "law.py:Nope", "",
     "controllers.c.kind: law.py:Nope: no class 'Nope' in law.py (its controller classes: Damped)"),
    # the imported Composite is no class *of the file*: nothing to list
    ("no-such-class-none-listed", "from srfm_cli.api import Composite\nVALUE = 1\n", "law.py:Nope", "",
     "controllers.c.kind: law.py:Nope: no class 'Nope' in law.py"),
    ("plain-class", PLUGIN + "\n\nclass Plain:\n    law = damped\n", "law.py:Plain", "",
     "controllers.c.kind: law.py:Plain: Plain is not a controller (expected a @dataclass(frozen=True) subclass of "
     "srfm_cli.api.Composite)"),
    ("dataclass-not-a-controller", PLUGIN + "\n\n@dataclass(frozen=True)\nclass Gains:\n    kp: float = 1.0\n",
     "law.py:Gains", "", "controllers.c.kind: law.py:Gains: Gains is not a controller (expected a "
     "@dataclass(frozen=True) subclass of srfm_cli.api.Composite)"),
    ("no-law", PLUGIN.replace("    law = damped\n", ""), "law.py:Damped", "",
     "controllers.c.kind: law.py:Damped: Damped has no law (set law = a function decorated with srfm_cli.api.law)"),
    # undecorated, the class's law is checked at load; decorated, @law refuses it when the file runs
    ("wrong-arguments", FEW_ARGS.replace("@law\n", ""), "law.py:Damped", "",
     f"controllers.c.kind: law.py:Damped: law: {NINETEEN}"),
    ("wrong-arguments-decorated", FEW_ARGS, "law.py:Damped", "",
     f"controllers.c.kind: plug-in file {{dir}}/law.py failed to load (line {DECORATOR_LINE}): LawError: {NINETEEN}"),
    ("undefined-function", with_body("tau[0] = undefined_function(t)\nreturn True\n"), "law.py:Damped", "",
     NO_COMPILE + "<...>"),
    ("index-a-float", with_body("tau[0] = t[0]\nreturn True\n"), "law.py:Damped", "", NO_COMPILE + "<...>"),
    ("raises", with_body('if t >= 0.0:\n    raise ValueError("boom")\nreturn True\n'), "law.py:Damped", "",
     "controllers.c.kind: law.py:Damped: the law raised ValueError at the initial state: boom"),
    ("returns-false", with_body("return False\n"), "law.py:Damped", "",
     "controllers.c.kind: law.py:Damped: the law returned False at the initial state"),
    ("nan-input", with_body("for i in range(5):\n    tau[i] = 0.0\ntau[2] = math.nan\nreturn True\n"), "law.py:Damped",
     "", "controllers.c.kind: law.py:Damped: the law gave non-finite inputs at the initial state: "
     "tau = [0.0, 0.0, nan, 0.0, 0.0]"),
    ("infinite-state-rate", with_body("for i in range(5):\n    tau[i] = 0.0\ndz[0] = math.inf\nreturn True\n",
                                      PLUGIN.replace("    law = damped\n", "    law = damped\n    law_states = 1\n")),
     "law.py:Damped", "", "controllers.c.kind: law.py:Damped: the law gave non-finite state rates at the initial "
     "state: dz = [inf]"),
    ("raises-at-import", IMPORT_ERROR, "law.py:Damped", "",
     f"controllers.c.kind: plug-in file {{dir}}/law.py failed to load (line {IMPORT_LINE}): RuntimeError: not today"),
    ("kind-without-class", PLUGIN, "law.py", "", f"controllers.c.kind: expected {KINDS}, got 'law.py'"),
    ("kind-bad-class-name", PLUGIN, "law.py:1bad", "",
     "controllers.c.kind: expected a plug-in as \"FILE.py:CLASS\" (a Python file and a class name), got 'law.py:1bad'"),
    ("number-given-a-string", PLUGIN, "law.py:Damped", 'kp = "high"\n', "controllers.c.kp: expected a number, got 'high'"),
    ("list-of-wrong-length", PLUGIN, "law.py:Damped", "weights = [1.0, 2.0]\n",
     "controllers.c.weights: expected a list of 3 numbers, got a list [1.0, 2.0]"),
    ("unknown-parameter", PLUGIN, "law.py:Damped", "gain = 1.0\n",
     "controllers.c.gain: unknown parameter of kind 'law.py:Damped' (expected one of <...>, weights)"),
    ("own-validate", PLUGIN, "law.py:Damped", "kp = -1.0\n", "controllers.c.kp: expected a non-negative gain, got -1.0"),
    # the same check on a value of a sweep of the plug-in's parameter
    ("own-validate-in-sweep", PLUGIN, "law.py:Damped", '[sweep]\n"controllers.c.kp" = [1.0, -2.0]\n',
     "controllers.c.kp: expected a non-negative gain, got -2.0"),
]


def _check_refused(r, study: Path, message: str) -> None:
    """Exit 2, nothing on stdout, one line on stderr: "srfm: STUDY: " and the message."""
    assert r.exit_code == 2 and not r.stdout, (r.exit_code, r.output)
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    head, marker, tail = message.partition("<...>")
    prefix = f"srfm: {study}: {head}"
    if marker:
        assert lines[0].startswith(prefix) and lines[0].endswith(tail) and len(lines[0]) > len(prefix), lines[0]
    else:
        assert lines[0] == prefix, lines[0]


@pytest.mark.parametrize(("plugin", "kind", "extra", "message"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_bad_plugin_is_refused_in_one_line_by_validate_and_run_before_anything_is_written(
        tmp_path, plugin, kind, extra, message):
    study = write_case(tmp_path, plugin, kind, extra)
    message = message.replace("{dir}", str(tmp_path.resolve()))
    results = tmp_path / "results"
    # validate, run, and validate again (a second load in the same process: the file's module is
    # cached by content; the refusal must not be)
    for argv in (["validate", str(study)], ["run", str(study), "--results", str(results), "-q"],
                 ["validate", str(study)]):
        _check_refused(cli.invoke(app, argv), study, message)
    # refused before the results root is touched: no study folder, not even the root
    assert not results.exists()


def test_a_composite_subclass_without_dataclass_is_refused(tmp_path):
    # the class is not a controller dataclass: its kp would be no study key and no entry of prm
    plugin = PLUGIN.replace("@dataclass(frozen=True)\nclass Damped", "class Damped")
    study = write_case(tmp_path, plugin)
    r = cli.invoke(app, ["validate", str(study)])
    assert r.exit_code == 2 and "Damped is not a controller" in r.stderr, r.output


def test_a_law_that_does_not_compile_is_refused_with_the_reason(tmp_path):
    study = write_case(tmp_path, with_body("tau[0] = undefined_function(t)\nreturn True\n"))
    r = cli.invoke(app, ["validate", str(study)])
    assert r.exit_code == 2 and "undefined_function" in r.stderr, r.stderr


def test_a_law_that_allocates_arrays_compiles_and_runs(tmp_path):
    # a law may allocate (numba's reference counting is then compiled in): no error, and the
    # computed-torque PD through an allocated array is the built-in pd to the bit (same terms in
    # the same order: M (p_d'' - Kd e' - Kp e) + C p_s')
    alloc = with_body("""\
        g = np.empty(5)
        for j in range(5):
            g[j] = pdd[j] - prm[1] * ed[j] - prm[0] * e[j]
        for i in range(5):
            s = 0.0
            for j in range(5):
                s += M[i, j] * g[j]
            tau[i] = s + Cp[i]
        return True
        """, PLUGIN.replace("import math\n", "import math\n\nimport numpy as np\n"))
    study = write_case(tmp_path, alloc)
    r = cli.invoke(app, ["validate", str(study)])
    assert r.exit_code == 0, r.output
    sc = ScenarioParams(t_end=1.0, move=(0.0, 3.0), record_dt=0.05)
    runs = [simulate(RunConfig(controller=c, scenario=sc, impact=ImpactParams(t=0.5, duration=0.1)))
            for c in (controller_class("law.py:Damped", tmp_path)(kp=100.0, kd=20.0), make_controller("pd"))]
    assert [r.status for r in runs] == ["ok", "ok"], [r.reason for r in runs]
    assert np.array_equal(runs[0].block, runs[1].block)


def test_validate_names_every_plugin_file_the_study_runs(tmp_path, monkeypatch):
    # a study that names a plug-in runs its code: validate says which files, once each, by their
    # absolute path even for a study given by a relative path
    (tmp_path / "laws").mkdir()
    (tmp_path / "laws" / "law.py").write_text(PLUGIN)
    text = STUDY.replace("KIND", "laws/law.py:Damped") + (
        '\n[controllers.stiff]\nkind = "laws/law.py:Damped"\nkp = 400.0\n\n[controllers.builtin]\nkind = "pd"\n')
    (tmp_path / "study.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    r = cli.invoke(app, ["validate", "study.toml"])
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0] == "study.toml: study 'plug', 3 runs"
    named = [line for line in lines if "loads and runs the code of the plug-in" in line]
    assert named == [f"  loads and runs the code of the plug-in {(tmp_path / 'laws' / 'law.py').resolve()}"]
    # a study of built-in kinds only runs no one's code: no such line
    (tmp_path / "builtin.toml").write_text(STUDY.replace("KIND", "pd"))
    r = cli.invoke(app, ["validate", "builtin.toml"])
    assert r.exit_code == 0 and "plug-in" not in r.stdout, r.output


PD_PLUGIN = f"""\
from dataclasses import dataclass

import numpy as np

from srfm_cli.api import Composite, law


{inspect.getsource(builtin_pd.computed_torque_pd.py_func)}

@dataclass(frozen=True)
class PdPlugin(Composite):
    law = computed_torque_pd

    kp: float = 100.0
    kd: float = 20.0
    lqr: bool = False

    def law_parameters(self, design):
        return np.r_[np.full(5, self.kp), np.full(5, self.kd)]
"""


@pytest.mark.parametrize("setting", [
    dict(ctrl={}, impact=ImpactParams(enabled=False), delta=0.0),
    # the fast part (reference shift), a capture with its blackout, a held law and a plant off nominal
    dict(ctrl=dict(lqr=True, control_period=0.01), impact=ImpactParams(t=0.5, duration=0.1), delta=0.15),
], ids=["plain", "fast-part-impact-hold"])
def test_a_plugin_copy_of_the_builtin_pd_law_runs_bit_for_bit_as_the_builtin(tmp_path, setting):
    # the built-in law's own source in a plug-in file: the plug-in path is the built-in path, so
    # every sample of every column is the same to the bit (and the integrator took the same steps)
    assert "@law" in PD_PLUGIN
    (tmp_path / "pd_law.py").write_text(PD_PLUGIN)
    gains = dict(kp=150.0, kd=25.0, **setting["ctrl"])
    plugin = controller_class("pd_law.py:PdPlugin", tmp_path)(**gains)
    builtin = make_controller("pd", **gains)
    # the first second of a 3-s move (a 1-s move to the goal is too fast for the fast part: with it
    # NMPC-LQR and PD diverge alike, a singular arm at 0.6 s)
    sc = ScenarioParams(t_end=1.0, move=(0.0, 3.0), record_dt=0.02)
    runs = [simulate(RunConfig(controller=c, scenario=sc, impact=setting["impact"], delta=setting["delta"]))
            for c in (builtin, plugin)]
    assert [r.status for r in runs] == ["ok", "ok"], [r.reason for r in runs]
    assert runs[0].columns == runs[1].columns and runs[0].block.shape == runs[1].block.shape
    assert runs[0].block.shape[0] == 51  # 1 s at 0.02 s: the whole run is compared
    assert np.array_equal(runs[0].block, runs[1].block)
    for key in ("rhs_evaluations", "steps", "rejected_steps"):
        assert runs[0].stats[key] == runs[1].stats[key], key


def _short(text: str) -> str:
    """examples/controllers/compare.toml, its first second (of the default 10-s move) without the
    capture (an early capture is too much for super-twisting's first-choice gains)."""
    assert "[scenario]" not in text and "[impact]" not in text  # the example runs the paper's scenario
    return text + "\n[scenario]\nt_end = 1.0\nrecord_dt = 0.05\n\n[impact]\nenabled = false\n"


@pytest.fixture(scope="module")
def example_stores(tmp_path_factory):
    """The example plug-ins and a short compare.toml, run on two threads and on two loky workers."""
    folder = tmp_path_factory.mktemp("examples")
    for path in EXAMPLES.glob("*.py"):
        shutil.copy(path, folder)
    study = folder / "compare.toml"
    study.write_text(_short((EXAMPLES / "compare.toml").read_text()))
    stores = {}
    for backend in ("threads", "loky"):
        root = folder / backend
        r = cli.invoke(app, ["run", str(study), "--results", str(root), "--backend", backend, "--jobs", "2", "-q"])
        assert r.exit_code == 0, r.output
        stores[backend] = StudyStore(root / "plugin-compare")
    return load_study(study), stores


def test_loky_workers_run_the_example_plugins_bit_for_bit_as_threads(example_stores):
    # a loky worker loads the plug-in from its file (the controller travels as file, digest,
    # class and values): its runs are the same to the bit as those of this process's threads
    study, stores = example_stores
    ids = sorted(r.run_id for r in study.runs)
    assert len(ids) == 12 and {r.kind for r in study.runs} >= {"adaptive.py:AdaptiveComputedTorque",
                                                             "super_twisting.py:SuperTwisting"}
    tables = {}
    for backend, store in stores.items():
        runs = store.runs().sort_values("run_id").reset_index(drop=True)
        assert list(runs.run_id) == ids and (runs.status == "ok").all(), runs[["controller", "status", "error"]]
        where = ["timeseries", *LOCATION, BATCH_COLUMN]
        assert runs[where].notna().all().all()
        tables[backend] = runs.drop(columns=["wall_s", *where])
    # every metric and the stored configuration the same (the time it took and where its
    # samples lie in the batches aside: the workers return their runs in another order)
    pd.testing.assert_frame_equal(tables["threads"], tables["loky"], check_exact=True)
    for run_id in ids:
        a, b = (stores[k].timeseries(run_id) for k in ("threads", "loky"))
        assert len(a) == 21  # 1 s at 0.05 s
        pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_the_law_states_are_stored_by_name_and_start_at_zero(example_stores):
    # the adaptive law's estimates and the super-twisting law's integral states are stored as
    # z_<name>; they start at zero (the nominal model, no integral) and the law moves them
    study, stores = example_stores
    names = {"adaptive": ["z_d_sigma", "z_d_mass"],
             "twisting": ["z_w_xb", "z_w_yb", "z_w_theta0", "z_w_xe", "z_w_ye"], "smc": [], "nmpc": []}
    for r in study.runs:
        ts = stores["threads"].timeseries(r.run_id)
        assert [c for c in ts.columns if c.startswith("z_")] == names[r.controller], (r.controller, list(ts.columns))
        for col in names[r.controller]:
            assert ts[col].iloc[0] == 0.0 and np.all(np.isfinite(ts[col])), (r.controller, col)
        if names[r.controller]:
            assert np.abs(ts[names[r.controller]].to_numpy()).max() > 0.0, r.controller


def test_a_worker_without_the_plugin_file_or_with_another_version_of_it_names_the_file(tmp_path):
    path = tmp_path / "law.py"
    path.write_text(PLUGIN)
    ctrl = controller_class("law.py:Damped", tmp_path)(kp=5.0, weights=(4.0, 5.0, 6.0))
    data = pickle.dumps(ctrl)
    # it travels as (file, content digest, class, values), not by the module's made-up name,
    # which a worker could not import
    assert b"srfm_plugin_" not in data
    back = pickle.loads(data)
    assert back == ctrl and type(back) is type(ctrl)
    # the file changed (a comment is a change: the content is part of the run): the worker's
    # controller fails its run with the reason (unpickling itself never fails: a broken pool
    # would lose the study's other runs)
    path.write_text(PLUGIN + "# edited\n")
    with pytest.raises(ParameterError) as changed:
        pickle.loads(data).compiled_law()
    assert str(path.resolve()) in str(changed.value) and "changed" in str(changed.value), changed.value
    # the file is not there
    path.unlink()
    with pytest.raises(ParameterError) as missing:
        pickle.loads(data).compiled_law()
    assert str(path.resolve()) in str(missing.value) and "not found" in str(missing.value), missing.value


def test_a_loky_worker_without_the_plugin_file_fails_the_run_with_a_message_naming_it(tmp_path):
    # the file is gone (or edited) between loading the study and a worker's unpickling of a batch
    shutil.copy(EXAMPLES / "adaptive.py", tmp_path)
    (tmp_path / "study.toml").write_text(ADAPTIVE_STUDY.replace('[controllers.pd]\nkind = "pd"\n', ""))
    study = load_study(tmp_path / "study.toml")
    (tmp_path / "adaptive.py").unlink()
    run_study(study, tmp_path / "results", jobs=2, backend="loky", progress=False)
    # every run is stored as failed, with the reason naming the file (the study goes on)
    runs = StudyStore(tmp_path / "results" / "adapt").runs()
    assert len(runs) == len(study.runs) and set(runs.status) == {"failed"}
    for reason in runs.error:
        assert str(tmp_path / "adaptive.py") in reason and "not found" in reason and "worker" in reason, reason


ADAPTIVE_STUDY = """\
[study]
name = "adapt"

[scenario]
t_end = 1.0
move = [0.0, 3.0]
record_dt = 0.05

[impact]
t = 0.5
duration = 0.1

[uncertainty]
delta = [0.0, 0.2]

[controllers.adaptive]
kind = "adaptive.py:AdaptiveComputedTorque"

[controllers.pd]
kind = "pd"
"""


def _series(store: StudyStore, ids: dict) -> dict:
    return {key: store.timeseries(run_id).drop(columns="run_id") for key, run_id in ids.items()}


def test_a_cosmetic_edit_of_a_plugin_changes_its_run_ids_but_not_its_results(tmp_path):
    src = tmp_path / "a"
    src.mkdir()
    shutil.copy(EXAMPLES / "adaptive.py", src)
    study = src / "study.toml"
    study.write_text(ADAPTIVE_STUDY)

    def ids(path):
        return {(r.controller, r.delta): r.run_id for r in load_study(path).runs}

    before = ids(study)
    assert len(before) == 4
    # the path is not part of the run: the study moved elsewhere (file and all) keeps its ids
    shutil.copytree(src, tmp_path / "b")
    assert ids(tmp_path / "b" / "study.toml") == before
    results = tmp_path / "results"
    r = cli.invoke(app, ["run", str(study), "--results", str(results), "-q", "-j", "1"])
    assert r.exit_code == 0, r.output
    store = StudyStore(results / "adapt")
    stored = _series(store, before)

    with open(src / "adaptive.py", "a") as fh:
        fh.write("\n# a comment changes no result, but it is other code\n")
    after = ids(study)
    for key in before:  # the plug-in's runs are new runs; the built-in's stay
        assert (after[key] != before[key]) == (key[0] == "adaptive"), key
    # a stored run of the earlier file cannot be rebuilt from the edited one
    old = json.loads(store.run_row(before[("adaptive", 0.0)])["config_json"])
    with pytest.raises(StudyError, match="changed since the run was configured"):
        config_from_resolved(old)
    r = cli.invoke(app, ["run", str(study), "--results", str(results), "-q", "-j", "1", "--force"])
    assert r.exit_code == 0, r.output
    runs = store.runs().set_index("run_id")
    assert set(after.values()) <= set(runs.index) and (runs.loc[list(after.values()), "status"] == "ok").all()
    # the same code, the same results: every stored sample as before the edit
    again = _series(store, after)
    for key in before:
        pd.testing.assert_frame_equal(again[key], stored[key], check_exact=True)


@pytest.mark.parametrize(("old", "new", "message"), [
    ("[controllers.c]", '[controllers."../escape"]', "controllers.../escape: expected a name of letters, digits, '_' or '-'"),
    ("[controllers.c]", '[controllers."a/b"]', "controllers.a/b: expected a name of letters, digits, '_' or '-'"),
    ('name = "plug"', 'name = "../escape"', "study.name: expected letters, digits, '_' or '-' only, got '../escape'"),
    ('name = "plug"', 'name = ".."', "study.name: expected letters, digits, '_' or '-' only, got '..'"),
    ('name = "plug"', 'name = "ABS"', "study.name: expected letters, digits, '_' or '-' only, got 'ABS'"),
], ids=["controller-dotdot", "controller-slash", "study-dotdot", "study-parent", "study-absolute"])
def test_no_name_in_a_study_file_can_lead_outside_the_results_root(tmp_path, old, new, message):
    # names become folders and file names: only letters, digits, '_' and '-' (NAME_RE), so a
    # study is refused in one line and nothing is written anywhere
    target = str(tmp_path / "escape")
    study = write_case(tmp_path)
    text = study.read_text()
    assert old in text
    study.write_text(text.replace(old, new.replace("ABS", target)))
    message = message.replace("ABS", target)
    results = tmp_path / "results"
    for argv in (["validate", str(study)], ["run", str(study), "--results", str(results), "-q"]):
        _check_refused(cli.invoke(app, argv), study, message)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["law.py", "study.toml"]


def test_the_compiled_kernels_are_found_from_a_checkout_at_another_path(tmp_path):
    # the cache of srfm's kernels is keyed on the package's content, not its path: a copy of the
    # package elsewhere loads every kernel from the same cache and compiles none (a compile
    # of the integrator alone takes minutes); and a new plug-in, compiled there for the first
    # time, compiles alone: no dispatcher of srfm misses its cache
    (tmp_path / "clock.py").write_text(CLOCK)
    simulate(RunConfig(scenario=ScenarioParams(t_end=0.05, move=(0.0, 0.05)), impact=ImpactParams(enabled=False)))
    copy = tmp_path / "elsewhere"
    shutil.copytree(ROOT / "srfm_cli", copy / "srfm_cli", ignore=shutil.ignore_patterns("__pycache__"))
    code = textwrap.dedent("""\
        import json
        import srfm_cli
        from srfm_cli import integrator
        from srfm_cli.params import ImpactParams, ScenarioParams
        from srfm_cli.simulate import RunConfig, simulate
        import sys
        from numba.core.registry import CPUDispatcher
        from srfm_cli.controllers.plugins import controller_class
        r = simulate(RunConfig(scenario=ScenarioParams(t_end=0.05, move=(0.0, 0.05)),
                               impact=ImpactParams(enabled=False)))
        plug = controller_class("clock.py:Clock")
        r2 = simulate(RunConfig(controller=plug(), scenario=ScenarioParams(t_end=0.05, move=(0.0, 3.0)),
                                impact=ImpactParams(enabled=False)))
        st = integrator.rk_segment.stats
        own = {id(v): v for name, m in list(sys.modules.items()) if name.startswith("srfm_cli")
               for v in vars(m).values() if isinstance(v, CPUDispatcher) and v._cache_hits is not None}
        missed = [v.__name__ for v in own.values() if sum(v.stats.cache_misses.values())]
        print(json.dumps({"file": srfm_cli.__file__, "status": [r.status, r2.status],
                          "digest": srfm_cli._source_digest(), "cache": st.cache_path,
                          "hits": sum(st.cache_hits.values()), "misses": sum(st.cache_misses.values()),
                          "missed": missed, "checked": len(own)}))
        """)
    env = {**os.environ, "PYTHONPATH": str(copy)}
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert Path(out["file"]) == copy / "srfm_cli" / "__init__.py"  # the copy ran, not this checkout
    assert out["status"] == ["ok", "ok"] and out["digest"] == srfm_cli._source_digest()
    assert Path(out["cache"]).is_relative_to(srfm_cli.compiled_cache_root())
    assert out["hits"] >= 1 and out["misses"] == 0, out
    assert out["checked"] >= 5 and out["missed"] == [], out


CLOCK = f"""\
from dataclasses import dataclass

from srfm_cli.api import Composite, law


@law
def clock({ARGS}):
    for i in range(5):  # computed-torque PD, so that the arm moves as usual
        s = 0.0
        for j in range(5):
            s += M[i, j] * (pdd[j] - 20.0 * ed[j] - 100.0 * e[j])
        tau[i] = s + Cp[i]
    dz[0] = 1.0 + t  # a state whose rate is the sampling instant's clock
    return True


@dataclass(frozen=True)
class Clock(Composite):
    lqr: bool = False
    law = clock
    law_states = 1
    state_names = ("clock",)
"""


@pytest.mark.parametrize("period", [0.0, 0.01])
def test_a_law_state_integrates_its_rate_continuously_or_held_between_samples(tmp_path, period):
    # continuous: z = t + t^2 / 2; under a zero-order hold of period Tc the rate is sampled with
    # the input and held: z(k Tc) = sum_{j<k} Tc (1 + j Tc), the forward-Euler sum (they differ by
    # Tc t / 2, 2.5e-3 at 0.5 s)
    (tmp_path / "clock.py").write_text(CLOCK)
    cls = controller_class("clock.py:Clock", tmp_path)
    r = simulate(RunConfig(controller=cls(control_period=period), impact=ImpactParams(enabled=False),
                           scenario=ScenarioParams(t_end=0.5, move=(0.0, 3.0), record_dt=0.01)))
    assert r.status == "ok", r.reason
    ts = r.timeseries
    t, z = ts["t"].to_numpy(), ts["z_clock"].to_numpy()
    if period == 0.0:
        expected = t + t**2 / 2
        tol = 1e-9
    else:
        k = np.rint(t / period)
        expected = period * k + period**2 * k * (k - 1) / 2
        tol = 1e-12
    np.testing.assert_allclose(z, expected, atol=tol, rtol=0)
    assert abs(z[-1] - (0.5 + 0.125)) > 2e-3 if period else True  # the two are told apart


def test_the_poles_of_a_sampled_loop_with_law_states(tmp_path):
    # the clock state does not feed back: under a hold its eigenvalue is that of a held integrator,
    # mu = 1 (ln mu / Tc = 0 within the estimate), and the rest of the loop is the built-in pd's
    from srfm_cli.analysis import closed_loop_poles

    (tmp_path / "clock.py").write_text(CLOCK)
    cls = controller_class("clock.py:Clock", tmp_path)
    sc = ScenarioParams(move=(0.0, 3.0))
    mine = closed_loop_poles(RunConfig(controller=cls(control_period=0.005), scenario=sc))
    builtin = closed_loop_poles(RunConfig(controller=make_controller("pd", control_period=0.005), scenario=sc))
    for a, b in zip(mine, builtin, strict=True):
        assert len(a.eigenvalues) == len(b.eigenvalues) + 1
        i = int(np.argmin(np.abs(a.eigenvalues)))
        assert abs(a.eigenvalues[i]) < 1e-6, a.eigenvalues[i]
        rest = np.sort_complex(np.delete(a.eigenvalues, i))
        np.testing.assert_allclose(rest, np.sort_complex(b.eigenvalues), rtol=1e-6, atol=1e-6)


def test_simulate_runs_a_plugin_by_its_kind(tmp_path, monkeypatch):
    # srfm simulate FILE.py:CLASS, FILE relative to the current folder, with the composite's options
    (tmp_path / "clock.py").write_text(CLOCK)
    monkeypatch.chdir(tmp_path)
    r = cli.invoke(app, ["simulate", "clock.py:Clock", "--no-lqr", "--t-end", "6.0"])
    assert r.exit_code == 0, r.output
    assert "controller clock.py:Clock (slow model coupled, fast part off)" in r.output and "status: ok" in r.output


@pytest.mark.parametrize("body, message", [
    # compiled code checks no bounds: the smoke call hands the law views of longer buffers
    ("for i in range(5):\n    tau[i] = 0.0\ndz[0] = 0.0\ndz[1] = 1.0\nreturn True\n", "wrote past its outputs"),
    ("for i in range(5):\n    tau[i] = prm[3 + i]\nreturn True\n", "non-finite inputs"),
], ids=["writes past dz", "reads past prm"])
def test_a_law_that_steps_outside_its_arrays_is_refused(tmp_path, body, message):
    # one state (dz has one entry); prm = [kp, kd, 3 weights]
    plugin = with_body(body).replace("    law = damped\n", "    law = damped\n    law_states = 1\n")
    study = write_case(tmp_path, plugin)
    r = cli.invoke(app, ["validate", str(study)])
    assert r.exit_code == 2 and message in r.stderr and len(r.stderr.splitlines()) == 1, r.output


def test_an_imported_or_inheriting_class_is_refused(tmp_path):
    # naming a class the file imports would rebind the built-in kind; a subclass of a built-in
    # kind that adds parameters would not pack them (it inherits law_parameters)
    (tmp_path / "law.py").write_text("from srfm_cli.controllers.nmpc_lqr import NmpcLqr\n")
    r = cli.invoke(app, ["validate", str(write_case(tmp_path, None, "law.py:NmpcLqr"))])
    assert r.exit_code == 2 and "is not defined in law.py" in r.stderr, r.output
    assert make_controller("nmpc_lqr").kind == "nmpc_lqr"
    (tmp_path / "law.py").write_text(textwrap.dedent("""\
        from dataclasses import dataclass
        from srfm_cli.controllers.nmpc_lqr import NmpcLqr

        @dataclass(frozen=True)
        class More(NmpcLqr):
            extra: float = 1.0
        """))
    r = cli.invoke(app, ["validate", str(write_case(tmp_path, None, "law.py:More"))])
    assert r.exit_code == 2 and "inherits law_parameters from NmpcLqr" in r.stderr, r.output
