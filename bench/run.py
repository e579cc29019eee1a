"""Benchmark of ``kgdata run`` on the demo recipe: 1 and 2 local workers, and a 2-worker Dask
LocalCluster, each into a fresh output folder, in one run. Prints wall time per stage and the
ratio of each executor against 1 local worker (the baseline), and checks that the data
outputs are identical.

    .venv/bin/python bench/run.py [--recipe recipes/demo.toml]
"""

from __future__ import annotations

import argparse
import hashlib
import tempfile
import time
from pathlib import Path

from kgdata.batch.executors import DaskExecutor, LocalExecutor, use_executor
from kgdata.pipeline.recipe import load_recipe
from kgdata.pipeline.run import run_recipe

REPO = Path(__file__).resolve().parents[1]
RECORDS = {"report.json", "run.json", "run.log", "index.html", "scene.json", "summary.json",
           ".kgdata.lock"}


def data_digest(root: Path) -> str:
    """Hash of every output file, with the output folder's own path (in provenance records)
    replaced, so runs into different folders compare equal when their data is."""
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*")):
        if path.is_file() and path.name not in RECORDS:
            content = path.read_bytes().replace(str(root).encode(), b"<out>")
            digest.update(str(path.relative_to(root)).encode() + content)
    return digest.hexdigest()


def timed_run(recipe_path: Path, out: Path, executor) -> tuple[float, dict]:
    start = time.perf_counter()
    with use_executor(executor):
        summary = run_recipe(load_recipe(recipe_path, out))
    return time.perf_counter() - start, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", type=Path, default=REPO / "recipes" / "demo.toml")
    args = parser.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in (("local, 1 worker", lambda: LocalExecutor(1)),
                           ("local, 2 workers", lambda: LocalExecutor(2)),
                           ("dask LocalCluster, 2 workers", lambda: DaskExecutor(n_workers=2))):
            executor = make()
            out = Path(tmp) / name.replace(" ", "_").replace(",", "")
            try:
                seconds, summary = timed_run(args.recipe, out, executor)
            finally:
                if isinstance(executor, DaskExecutor):
                    executor.close()
            rows[name] = (seconds, summary, data_digest(out))
    baseline = rows["local, 1 worker"][0]
    stages = list(rows["local, 1 worker"][1]["stages"])
    print(f"{'executor':30s} {'total s':>8s} {'ratio':>6s}  " + " ".join(f"{s:>13s}"
                                                                     for s in stages))
    for name, (seconds, summary, _) in rows.items():
        per_stage = " ".join(f"{summary['stages'][s]['seconds']:13.1f}" for s in stages)
        print(f"{name:30s} {seconds:8.1f} {baseline / seconds:5.2f}x  {per_stage}")
    digests = {digest for _, _, digest in rows.values()}
    print("data outputs identical across executors:", len(digests) == 1)
    print("failed units:", {name: summary["failed"] for name, (_, summary, _) in rows.items()})


if __name__ == "__main__":
    main()
