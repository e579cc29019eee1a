"""numba's kernel cache location (``kgdata.compiled``): the user's choice kept, else a writable
folder of kgdata's."""

from __future__ import annotations

import os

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
