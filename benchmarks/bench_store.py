"""The results store at campaign scale: write, resume, read and query with synthetic runs.

    python benchmarks/bench_store.py [--runs 3000,100000] [--keep DIR]

One real run of the campaign's kind (2 s with a capture at 0.5 s, recorded every 50 ms: 41
samples of every column) is computed once; each synthetic run is that run with each column
scaled by its own seeded factor 1 + 1e-3 N(0, 1) (its floats compress like a computed run's, a
constant column stays constant), and its summary row the real one with its metrics perturbed
alike. Computing 100,000 runs would take
about an hour on 2 cores; what is measured here is the store alone:

- write: the runs through the study's batch writer (what `srfm run` does with finished runs),
  then the run index;
- files and bytes per run (``runs/`` and ``timeseries/``);
- resume: `srfm run` of the study with every run stored, as a fresh process (interpreter,
  imports and the study file included), best of 3;
- read: one run's time series through the store (what the report, `simulate --run` and
  `animate` do), mean over 200 runs in random order, a fresh store object each (no cache);
- query: `srfm query` of a maximum over every sample, and of one run's samples, fresh
  processes, best of 3.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from campaign import campaign_study  # noqa: E402


def best(cmd: list[str], reps: int = 3) -> float:
    out = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        out = min(out, time.perf_counter() - t)
    return out


def campaign(n: int, tmp: Path) -> None:
    from srfm_cli.runner import summary_row
    from srfm_cli.simulate import simulate
    from srfm_cli.store import StudyStore
    from srfm_cli.study import load_study

    path = tmp / f"campaign{n}.toml"
    path.write_text(campaign_study("campaign", n))
    study = load_study(path)
    assert len(study.runs) == n, len(study.runs)
    result = simulate(study.runs[0].config)
    rng = np.random.default_rng(1)
    root = tmp / f"results{n}"
    store = StudyStore(root / study.name)
    t = time.perf_counter()
    with store.lock():
        store.prepare(study.text, study.resolved_bytes())
        metrics = {k: v for k, v in summary_row(study.name, study.runs[0], result).items()}
        with store.batches() as writer:
            for run in study.runs:
                block = result.block * (1.0 + 1e-3 * rng.standard_normal(result.block.shape[1]))
                row = summary_row(study.name, run, result)
                row.update({k: v * (1.0 + 1e-3 * rng.standard_normal()) for k, v in metrics.items()
                            if isinstance(v, float) and k in result.metrics})
                writer.add(run.run_id, row, result.columns, np.asfortranarray(block))
        t_rows = time.perf_counter() - t
        store.rebuild_index()
    t_write = time.perf_counter() - t
    folder = store.folder
    files = [*(folder / "runs").iterdir(), *(folder / "timeseries").iterdir()]
    size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())  # the whole folder: index too
    print(f"{n:,} runs ({len(result.timeseries)} samples x {len(result.columns)} columns each): "
          f"write {t_write:.1f} s ({t_write / n * 1e3:.2f} ms a run; batches {t_rows:.1f} s, index "
          f"{t_write - t_rows:.1f} s); {len(files)} files ({n / len(files):.0f} runs a file), "
          f"{size / n / 1e3:.1f} kB a run (the whole study folder: batches, index, resolved.json)", flush=True)
    srfm = [sys.executable, "-m", "srfm_cli"]
    resume = best([*srfm, "run", str(path), "--results", str(root), "-q"])
    print(f"  resume (`srfm run`, every run stored, a fresh process): {resume:.2f} s", flush=True)
    order = rng.permutation(n)[:200]
    ids = [study.runs[i].run_id for i in order]
    t = time.perf_counter()
    for rid in ids:
        StudyStore(folder).timeseries_arrays(rid, ["t", "e_xe", "u1_tip"])
    t_first = (time.perf_counter() - t) / len(ids)
    reader = StudyStore(folder)
    reader.timeseries_arrays(ids[0], ["t"])
    t = time.perf_counter()
    for rid in ids:
        reader.timeseries_arrays(rid, ["t", "e_xe", "u1_tip"])
    t_read = (time.perf_counter() - t) / len(ids)
    print(f"  read one run's series: {t_first * 1e3:.1f} ms with a new store object (index read), "
          f"{t_read * 1e3:.2f} ms with the index read", flush=True)
    t = time.perf_counter()
    for rid in ids[:50]:
        StudyStore(folder).run_row(rid)
    print(f"  one run's row of the index (simulate --run, animate): {(time.perf_counter() - t) / 50 * 1e3:.1f} ms",
          flush=True)
    q_all = best([*srfm, "query", "SELECT max(abs(u1_tip)) FROM timeseries", "--results", str(root)])
    q_one = best([*srfm, "query", f"SELECT count(*) FROM timeseries WHERE run_id = '{ids[0]}'",
                  "--results", str(root)])
    print(f"  srfm query over every sample ({n * len(result.timeseries):,} rows): {q_all:.2f} s; "
          f"one run's samples: {q_one:.2f} s (fresh processes)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="3000,100000")
    ap.add_argument("--keep", default=None, help="write the stores under DIR (kept)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        where = Path(args.keep) if args.keep else Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        for n in (int(x) for x in args.runs.split(",")):
            campaign(n, where)


if __name__ == "__main__":
    main()
