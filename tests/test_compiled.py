"""numba's kernel cache location (``kgdata.compiled``): the user's choice kept, else a writable
folder of kgdata's."""

from __future__ import annotations

import os
import subprocess
import sys

import numba

from kgdata import compiled


def test_a_cache_folder_the_user_set_is_kept(monkeypatch, tmp_path):
    monkeypatch.setenv(compiled.CACHE_VARIABLE, str(tmp_path / "mine"))
    assert compiled.configure_cache() == str(tmp_path / "mine")
    assert os.environ[compiled.CACHE_VARIABLE] == str(tmp_path / "mine")


def test_without_a_setting_the_users_cache_folder_is_used(monkeypatch, tmp_path):
    monkeypatch.delenv(compiled.CACHE_VARIABLE, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    folder = compiled.configure_cache()
    assert folder == str(tmp_path / "cache" / "kgdata" / "numba")
    assert os.environ[compiled.CACHE_VARIABLE] == folder and os.path.isdir(folder)
    assert numba.config.CACHE_DIR == folder  # numba was imported already: told too


def test_an_unwritable_home_falls_back_to_the_temporary_folder(monkeypatch, tmp_path):
    monkeypatch.delenv(compiled.CACHE_VARIABLE, raising=False)
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocked))
    monkeypatch.setattr(compiled.tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    folder = compiled.configure_cache()
    assert folder.startswith(str(tmp_path / "tmp" / "kgdata-"))


def test_compilation_is_counted_also_where_kernels_are_imported_after_the_first_call():
    """A unit that imports kgdata's kernels lazily (numba not imported when its clock starts):
    what compiles after the import is counted (the clock used to start only at a call made
    after numba's import, so this unit reported 0 s), and the first call does not import
    numba itself (a stage without kernels does not pay for it)."""
    script = (
        "import sys\n"
        "from kgdata.compiled import compile_seconds\n"
        "before = compile_seconds()\n"
        "assert 'numba' not in sys.modules\n"
        "import kgdata.io.deflate\n"  # a module of kernels: its import starts the count
        "import numba\n"
        "kernel = numba.njit(lambda x: x * 2 + 1)\n"  # not cached: compiled here
        "assert kernel(3) == 7\n"
        "print(compile_seconds() - before)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          check=True)
    assert float(done.stdout) > 0.0
