"""The docs stay true: the study-file reference against the schema, every TOML snippet valid,
every command of the README and the docs a real command with real options."""

import dataclasses
import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from srfm_cli.cli import app
from srfm_cli.controllers import REGISTRY
from srfm_cli.controllers.base import Controller
from srfm_cli.controllers.composite import Composite
from srfm_cli.params import ImpactParams, RobotParams, ScenarioParams
from srfm_cli.study import load_study

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [ROOT / "README.md", *DOCS]


def _tables(text: str) -> dict[str, dict[str, str]]:
    """The key tables of the study-file reference: section heading -> {key: default text}."""
    out: dict[str, dict[str, str]] = {}
    section = None
    for line in text.splitlines():
        if line.startswith("## ") or (line and not line.startswith("|") and line.endswith(":")):
            section = line.strip("# :")
            out.setdefault(section, {})
        m = re.match(r"^\| `([A-Za-z_0-9]+)` \| ([^|]*) \|", line)
        if m and section is not None:
            out[section][m.group(1)] = m.group(2).strip()
    return out


def _doc_default(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, tuple):
        return "[" + ", ".join(repr(float(x)) for x in value) + "]"
    return repr(value)


def _check(section: dict[str, str], fields: dict, skip=()) -> None:
    for name, default in fields.items():
        if name in skip:
            continue
        assert name in section, f"{name} is missing from the study-file reference"
        if default is None:
            assert section[name].startswith("("), (name, section[name])
        else:
            assert section[name] == _doc_default(default), (name, section[name], _doc_default(default))


def _defaults(cls, exclude=()) -> dict:
    return {f.name: f.default for f in dataclasses.fields(cls) if f.name not in exclude}


def test_study_file_reference_matches_the_schema():
    tables = _tables((ROOT / "docs" / "study-file.md").read_text())
    robot = _defaults(RobotParams, exclude=("alpha",))
    robot["alpha_deg"] = 0.0
    _check(tables["`[robot]`"], robot)
    _check(tables["`[scenario]`"], _defaults(ScenarioParams))
    _check(tables["`[impact]`"], _defaults(ImpactParams))
    _check(tables["Every kind"], _defaults(Controller))
    base = set(_defaults(Controller))
    shared = {k: v for k, v in _defaults(Composite).items() if k not in base}
    shared.pop("lqr")  # its default differs by kind (pd: false), said in the row
    _check(tables["The composites (`nmpc_lqr`, `smc_lqr`, and `pd`)"], shared)
    for kind, cls in REGISTRY.items():
        own = {k: v for k, v in _defaults(cls).items() if k not in base and k not in _defaults(Composite)}
        if own:
            heading = next(h for h in tables if h.startswith(f"`{kind}`"))
            _check(tables[heading], own)
    # and nothing documented that the schema does not have
    documented = {k for t in tables.values() for k in t}
    known = set(robot) | set(_defaults(ScenarioParams)) | set(_defaults(ImpactParams)) | {"name", "description",
                                                                                            "baseline"}
    uncertainty = tables["`[uncertainty]`"]  # the keys load_study reads besides delta (a wrong one is refused)
    assert set(uncertainty) == {"samples", "sampling", "seed", "known"}
    assert uncertainty["sampling"] == '`"lhs"`' and uncertainty["seed"] == "0"
    known |= set(uncertainty)
    for cls in REGISTRY.values():
        known |= set(_defaults(cls))
    assert documented <= known, documented - known


def _snippets(path: Path) -> list[str]:
    return re.findall(r"```toml\n(.*?)```", path.read_text(), flags=re.S)


def _plugin_files(path: Path, folder: Path) -> None:
    """Write the page's Python blocks that define a plug-in class named by one of its TOML
    snippets (``kind = "FILE.py:CLASS"``) as FILE.py into ``folder``."""
    blocks = re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)
    for file, cls in re.findall(r'kind = "([A-Za-z_0-9]+\.py):([A-Za-z_0-9]+)"', path.read_text()):
        source = [b for b in blocks if re.search(rf"^class {cls}\b", b, flags=re.M)]
        if source:
            (folder / file).write_text(source[0])


@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.name)
def test_every_toml_snippet_is_a_valid_study(tmp_path, path):
    _plugin_files(path, tmp_path)
    for i, text in enumerate(_snippets(path)):
        study = tmp_path / f"{path.stem}_{i}.toml"
        study.write_text(text)
        assert len(load_study(study).runs) >= 1


def test_the_plugin_example_runs_as_the_builtin_law(tmp_path):
    # docs/adding-a-controller.md: the per-axis PD plug-in, copied as a user would, runs its study
    # and gives the built-in pd's runs to the last bit (the same law on the same path)
    from srfm_cli.store import StudyStore

    page = ROOT / "docs" / "adding-a-controller.md"
    _plugin_files(page, tmp_path)
    study = next(t for t in _snippets(page) if 'name = "per-axis-pd"' in t)
    (tmp_path / "pd_study.toml").write_text(study)
    r = CliRunner().invoke(app, ["run", str(tmp_path / "pd_study.toml"), "--results", str(tmp_path / "out"), "-q"])
    assert r.exit_code == 0, r.output
    store = StudyStore(tmp_path / "out" / "per-axis-pd")
    runs = store.runs()
    assert set(runs.status) == {"ok"} and len(runs) == 4
    for delta in (0.0, 0.2):
        pair = {row.controller: row.run_id for row in runs[runs.delta == delta].itertuples()}
        a, b = (store.timeseries(pair[c]).drop(columns="run_id") for c in ("builtin", "mine"))
        assert a.equals(b), delta


def _commands(path: Path) -> list[list[str]]:
    """Every `srfm ...` command of a page: lines of its code blocks (indented by four spaces) and
    inline code spans."""
    out = []
    found = []
    for line in path.read_text().splitlines():
        m = re.match(r"^    +(?:python3 -m pip install [^&]*&& )?(srfm [^#`]*)", line)
        if m:
            found.append(m.group(1))
        found += re.findall(r"`(srfm [^`]*)`", line)
    for command in found:
        for part in command.split("&&"):
            part = part.strip()
            if part.startswith("srfm "):
                out.append(shlex.split(re.sub(r"\[[^\]]*\]", "", part).replace("|", " ")))
    return out


HELP: dict[str, str] = {}


def _help(command: str) -> str:
    if command not in HELP:
        r = CliRunner().invoke(app, [command, "--help"], terminal_width=200)
        assert r.exit_code == 0, (command, r.output)
        HELP[command] = r.output
    return HELP[command]


@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.name)
def test_every_command_shown_exists_with_its_options(path):
    commands = _commands(path)
    if path.name == "README.md":
        assert len(commands) >= 8
    for argv in commands:
        assert argv[1] in {"run", "report", "validate", "poles", "list", "simulate", "animate", "query", "worst"}, argv
        text = _help(argv[1])
        for option in (a for a in argv[2:] if a.startswith("--")):
            assert option.split("=")[0] in text, (path.name, argv, option)


def test_readme_quick_start_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert "python3 -m pip install -e . && srfm run studies/uncertainty.toml && srfm report" in readme
    test_command = 'python3 -m pip install -e ".[test]" && python3 -m pytest -q'
    assert test_command in readme and test_command in ci
    main_job = "srfm run studies/uncertainty.toml && srfm report"  # (the test command installed srfm)
    assert main_job in ci.split(test_command, 1)[1]
    assert len(readme.splitlines()) <= 200


def test_no_page_sends_the_reader_outside_the_project():
    for path in PAGES:
        text = path.read_text()
        assert "DESIGN" not in text and "../shared" not in text, path.name
        for link in re.findall(r"\]\(([^)#]+)", text):
            if not link.startswith("http"):
                assert (path.parent / link).exists(), (path.name, link)


def test_the_readme_query_counts_only_the_current_study(tmp_path, monkeypatch):
    # the README's DuckDB example on a store holding a run of an earlier version of the study
    # (in_study false) and a failed run: neither enters the aggregate
    import ast

    import duckdb

    from srfm_cli.store import StudyStore

    store = StudyStore(tmp_path / "results" / "uncertainty")
    store.prepare("x", {"runs": [{"run_id": "a"}, {"run_id": "b"}]})
    rows = {"a": ("ok", 1.0), "b": ("failed", 100.0), "old": ("ok", 1000.0)}
    for rid, (status, value) in rows.items():
        store.write_run(rid, {"run_id": rid, "controller": "c", "status": status, "e_xe_median": value,
                              "u1_tip_tail_max": value})
    store.rebuild_index()
    code = re.search(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    query = re.search(r'duckdb\.sql\((.*)\)', code.replace('"\n           "', ""), re.S).group(1)
    monkeypatch.chdir(tmp_path)
    got = duckdb.sql(ast.literal_eval(query)).fetchall()  # the README's query string, as written
    assert got == [("c", 1.0, 1.0)], got
