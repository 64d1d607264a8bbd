"""The caches that keep a run's start lean (issue 19): fmpy's validation of an FMU's model
description once per file content, and the FMU cache's key from a stamp of its sources'
file identities. Each must notice a change: a changed FMU is validated again, a changed
source gives the key its full hash again."""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path

import fmpy
import pytest

from cosim import fmu as fmu_module
from cosim.errors import FmuArchiveError
from cosim.fmu import FmuArchive


def rewrite_model_description(src: Path, dst: Path, edit) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "modelDescription.xml":
                data = edit(data)
            zout.writestr(info, data)


@pytest.fixture
def validations(monkeypatch, tmp_path):
    """The `validate` argument of every read of a model description, in a fresh cache."""
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(fmu_module, "_OPENED", {})  # no archive opened earlier in-process
    calls: list[bool] = []
    real = fmpy.read_model_description

    def spy(filename, validate=True, **kwargs):
        calls.append(validate)
        return real(filename, validate=validate, **kwargs)

    monkeypatch.setattr(fmpy, "read_model_description", spy)
    return calls


def test_an_fmu_is_validated_once_per_content_and_a_changed_one_again(
        fmu_dir, tmp_path, validations) -> None:
    path = tmp_path / "FiveBarPlant.fmu"
    shutil.copy2(fmu_dir / "FiveBarPlant.fmu", path)
    first = FmuArchive.open(path)
    fmu_module._OPENED.clear()  # as a new process would
    second = FmuArchive.open(path)
    assert validations == [True, False]
    assert second.guid == first.guid and second.sha256 == first.sha256
    assert list(second.variables) == list(first.variables)

    # the same name, new content that fmpy's XSD validation refuses: validated, refused
    bad = tmp_path / "bad.fmu"
    rewrite_model_description(path, bad, lambda xml: xml.replace(
        b'fmiVersion="2.0"', b'fmiVersion="2.0" notAnFmiAttribute="1"', 1))
    path.unlink()
    bad.rename(path)
    fmu_module._OPENED.clear()
    with pytest.raises(FmuArchiveError, match="invalid modelDescription.xml"):
        FmuArchive.open(path)
    assert validations[-1] is True


# ---------------------------------------------------------------------------- the key's stamp
@pytest.fixture
def stamp_env(monkeypatch, tmp_path):
    from cosim import cache

    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(cache, "STAMP_RACY_SECONDS", 0.0)  # the files here are new
    return cache


def test_the_stamp_gives_the_hashes_until_a_file_or_the_context_changes(
        stamp_env, tmp_path) -> None:
    import hashlib
    import os
    import time

    files = [tmp_path / "a.py", tmp_path / "b.c"]
    for f, text in zip(files, ("x = 1\n", "int y;\n"), strict=True):
        f.write_text(text)
    computed: list[list[str]] = []

    def contents() -> list[str]:
        computed.append([hashlib.sha256(f.read_bytes()).hexdigest() for f in files
                         if f.is_file()])
        return computed[-1]

    def key(context: str = "") -> list[str]:
        time.sleep(0.05)  # past the file system's timestamp resolution
        return stamp_env.stamped_digests("t", files, contents, context)

    first = key()
    assert key() == first and len(computed) == 1  # from the stamp
    st = files[0].stat()
    files[0].write_text("x = 2\n")  # same size, same modification time: only ctime differs
    os.utime(files[0], ns=(st.st_atime_ns, st.st_mtime_ns))
    changed = key()
    assert len(computed) == 2 and changed != first
    assert changed == [hashlib.sha256(b"x = 2\n").hexdigest(), computed[0][1]]
    files.append(tmp_path / "new.py")
    files[-1].write_text("z = 3\n")
    assert len(key()[0]) and len(computed) == 3  # a file added
    files[-1].unlink()
    key()
    assert len(computed) == 4  # removed
    key("CC=clang")
    assert len(computed) == 5  # another context
    key("CC=clang")
    assert len(computed) == 5


def test_a_file_written_just_now_is_not_stamped(monkeypatch, tmp_path) -> None:
    """Within the file system's timestamp resolution a file can change again without its
    identity changing: such a file is hashed on every call until it is older."""
    from cosim import cache

    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    f = tmp_path / "a.py"
    f.write_text("x = 1\n")
    calls: list[int] = []
    for _ in range(2):
        cache.stamped_digests("t", [f], lambda: calls.append(1) or ["h"])
    assert len(calls) == 2


def test_the_stamped_inputs_cover_every_file_the_key_hashes(monkeypatch) -> None:
    from cosim import cache
    from fmu_src import build as python_build
    from fmu_src.native import build as native_build

    inputs = set(cache.key_inputs(native=True))
    hashed = (python_build._bundled_sources(python_build.SOURCE_DIR)
              + [python_build.SOURCE_DIR / k.slave_file for k in python_build.KINDS]
              + sorted((cache.PROJECT / "design").glob("*.py"))
              + sorted(native_build.C_DIR.glob("*.[ch]"))
              + sorted(Path(native_build.__file__).parent.glob("*.py"))
              + native_build.derivation_files()  # the native plant's robot file, derivation
              + [cache.PROJECT / "fmu_src" / n for n in ("build.py", "exit_fix.py",
                                                       "wrapper_guard.py", "wrapper_guard.c")])
    assert {p.resolve() for p in hashed if p.is_file()} <= {p.resolve() for p in inputs}
    path_dirs = [d for d in os.environ["PATH"].split(os.pathsep) if d]
    assert {Path(d) for d in path_dirs} <= inputs  # where the compiler is looked up


def test_the_key_from_its_stamp_is_the_key_from_the_contents(stamp_env) -> None:
    cache = stamp_env
    fresh = cache.cache_key(native=True)  # hashes the contents, writes the stamp
    stamp = next((cache.cache_root() / "key-stamps").glob("*-native-fmus.json"))
    assert cache.cache_key(native=True) == fresh  # from the stamp
    stamp.unlink()
    assert cache.cache_key(native=True) == fresh and cache.cache_key() != fresh


def test_the_log_writer_starts_before_the_master_is_imported() -> None:
    """`fivebar run` imports cosim.runner to start the log's writer process, which then boots
    on the other core while the master imports numpy and fmpy and loads the FMUs: so
    importing cosim.runner imports none of them."""
    import subprocess
    import sys

    code = ("import sys, cosim.runner\n"
            "heavy = ('numpy', 'fmpy', 'cosim.execution', 'cosim.system', 'cosim.fmu')\n"
            "print(' '.join(m for m in heavy if m in sys.modules))\n")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout.split()
    assert loaded == []


def test_run_starts_numpy_with_one_blas_thread_unless_the_user_chose(monkeypatch) -> None:
    """`fivebar run` (and sweep, demo) pin OpenBLAS to one thread before numpy loads: its
    pool costs CPU that a study's other workers need. A value the user set is kept;
    other subcommands (design's solvers) keep the library's default."""
    from cosim import cli

    seen = {}

    def fake_parse(self, argv):  # stop main() after its set-up, before any work
        seen["env"] = os.environ.get("OPENBLAS_NUM_THREADS")
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.argparse.ArgumentParser, "parse_args", fake_parse)
    for argv, preset, expected in ((["run", "x.toml"], None, "1"), (["sweep", "s.toml"], None, "1"),
                                   (["run", "x.toml"], "4", "4"), (["info", "x"], None, None)):
        if preset is None:
            monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
        else:
            monkeypatch.setenv("OPENBLAS_NUM_THREADS", preset)
        assert cli.main(argv) == 130
        assert seen["env"] == expected, argv
