"""Where `compilation_cache.enable` puts XLA's persistent cache, and what it leaves alone. That `dcling`
turns it on is tested through a real command: tests/navigation/test_export.py."""

from __future__ import annotations

from pathlib import Path

import jax

from dcling_jax import compilation_cache


def test_the_folder_is_the_users_cache_unless_dcling_compilation_cache_says_otherwise(monkeypatch, tmp_path):
    monkeypatch.delenv(compilation_cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compilation_cache.cache_dir() == tmp_path / "xdg" / "dcling-jax" / "xla"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert compilation_cache.cache_dir() == tmp_path / "home" / ".cache" / "dcling-jax" / "xla"
    monkeypatch.setenv(compilation_cache.ENV_VAR, str(tmp_path / "mine"))
    assert compilation_cache.cache_dir() == tmp_path / "mine"
    for off in ("off", "OFF", " off "):
        monkeypatch.setenv(compilation_cache.ENV_VAR, off)
        assert compilation_cache.cache_dir() is None


def test_a_cache_the_user_chose_for_jax_is_kept(monkeypatch, tmp_path):
    # conftest has set JAX_COMPILATION_CACHE_DIR and jax_compilation_cache_dir, as a user of JAX may.
    before = jax.config.jax_compilation_cache_dir
    assert before
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(compilation_cache.ENV_VAR, raising=False)
    assert compilation_cache.enable() is None
    assert jax.config.jax_compilation_cache_dir == before and not any(Path(tmp_path).iterdir())
