"""Several short native runs per Dask task (issue 19): each run of a batch is still its own
row, its failure its own (a refused sample fails alone, its neighbours in the batch are the
rows they are when run one per task); pythonfmu runs stay one per task."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

from native_helpers import native_dir  # noqa: F401  (fixture)

from cosim import sweep, sweep_worker
from cosim.study import parse_study

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "studies" / "mass_mismatch.toml"


def plan_for(fmu_dir: Path, samples: int):
    data = tomllib.loads(SHIPPED.read_text())
    data.update(samples=samples, stop_time=0.3, settle_time=0.15, gains={"designed": {}})
    return sweep.make_plan(parse_study(data, path=SHIPPED, fmu_dir=fmu_dir))


def test_a_batch_gives_each_run_its_own_row(native_dir, tmp_path, monkeypatch) -> None:  # noqa: F811
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    plan = plan_for(native_dir, 4)
    for sha, path in plan.fmu_files.items():
        sweep_worker.cached_fmu(sha, path.read_bytes())
    tasks = list(plan.tasks)
    # the second run is refused at set-up: a negative mass
    tasks[1] = replace(tasks[1], assignments=tasks[1].assignments + ("plant.m12=-1",))
    try:
        batch = sweep_worker.run_batch(tasks)
        alone = [sweep_worker.run_task(task) for task in tasks]
    finally:
        sweep_worker.close_children()
    assert [r["status"] for r in batch] == ["ok", "failed", "ok", "ok"]
    assert "m12" in batch[1]["message"]
    for a, b in zip(batch, alone, strict=True):
        assert {k: v for k, v in a.items() if k != "wall_time"} == {
            k: v for k, v in b.items() if k != "wall_time"}


def test_native_runs_are_batched_and_pythonfmu_runs_are_not(native_dir, fmu_dir) -> None:  # noqa: F811
    native, python = plan_for(native_dir, 2), plan_for(fmu_dir, 2)
    assert sweep.batch_size(native, 200, 2) == sweep.MAX_BATCH  # 25 tasks for 200 runs
    assert sweep.batch_size(native, 32, 2) == 2  # still 8 tasks per worker
    assert sweep.batch_size(native, 6, 2) == 1
    assert sweep.batch_size(python, 200, 2) == 1


def test_an_unchanged_fmu_is_read_once_and_a_changed_one_again(fmu_dir, tmp_path) -> None:
    """A study opens the same FMU files for every run: read, checked and validated once per
    process while the file is unchanged; a file written anew under the same name is read
    again (its hash is the new file's)."""
    import hashlib
    import shutil

    from cosim.fmu import FmuArchive

    path = tmp_path / "FiveBarPlant.fmu"
    shutil.copy2(fmu_dir / "FiveBarPlant.fmu", path)
    first = FmuArchive.open(path)
    assert FmuArchive.open(path) is first
    data = path.read_bytes() + b"\0"  # a zip with one byte of trailing garbage
    path.unlink()
    path.write_bytes(data)
    again = FmuArchive.open(path)
    assert again is not first and again.sha256 == hashlib.sha256(data).hexdigest()
