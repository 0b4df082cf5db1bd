"""`dcling export`: the serialised sampler, reloaded in a fresh process, matches the Policy."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from dcling_jax.cli import main
from dcling_jax.navigation.export import ExportError, is_exported_policy, load_exported
from dcling_jax.navigation.policy import Policy

pytestmark = pytest.mark.fast_compile  # plumbing, not numerics: XLA optimisation off (tests/helpers/compile_mode.py)


def test_exported_policy_in_a_fresh_process_matches_the_policy(tiny_nomad_checkpoint, tmp_path):
    out = tmp_path / "policy.bin"
    argv = ["export", str(tiny_nomad_checkpoint), str(out), "--num-goals", "2", "--num-samples", "2"]
    assert main(argv) == 0
    assert main(["export", str(tiny_nomad_checkpoint), str(out)]) == 2  # exists, no --force
    first = out.read_bytes()
    assert main([*argv, "--force"]) == 0
    assert is_exported_policy(out) and out.read_bytes() != first, "--force replaces a policy `dcling export` wrote"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.bin"], "no temporary left behind"

    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (4, 32, 32, 3), dtype=np.uint8)
    goals = rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    mask = np.array([0, 1], np.int32)
    key_data = np.asarray(jax.random.key_data(jax.random.key(3)))
    np.savez(tmp_path / "inputs.npz", obs=obs, goals=goals, mask=mask, key_data=key_data)

    script = textwrap.dedent(
        f"""
        import sys
        import numpy as np
        from dcling_jax.navigation.export import load_exported
        inputs = np.load({str(tmp_path / "inputs.npz")!r})
        waypoints, distances = load_exported({str(out)!r})(inputs["obs"], inputs["goals"], inputs["mask"], inputs["key_data"])
        np.savez({str(tmp_path / "outputs.npz")!r}, waypoints=waypoints, distances=distances)
        print(sorted(m for m in sys.modules if m.startswith("dcling_jax.")))
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "dcling_jax.models" not in done.stdout and "dcling_jax.methods" not in done.stdout
    exported = np.load(tmp_path / "outputs.npz")

    policy = Policy.from_checkpoint(tiny_nomad_checkpoint)
    waypoints, distances = policy.sample(obs, goals, mask, 2, jax.random.wrap_key_data(key_data))
    assert exported["waypoints"].shape == (2, 2, 8, 2)
    np.testing.assert_allclose(exported["waypoints"], waypoints, atol=1e-5)
    np.testing.assert_allclose(exported["distances"], distances, atol=1e-5)

    run = load_exported(out)
    with pytest.raises(ValueError, match="goal_images must be uint8"):
        run(obs, goals[:1], mask, key_data)
    with pytest.raises(TypeError, match="takes 4 inputs"):
        run(obs, goals, mask)

    legacy = tmp_path / "legacy.bin"  # as written before the header: the bare serialisation
    legacy.write_bytes(run.exported.serialize())
    assert not is_exported_policy(legacy)
    assert load_exported(legacy).exported.in_avals == run.exported.in_avals


def export_refusal(capsys, argv: list[str], *phrases: str) -> str:
    assert main(argv) == 2
    message = capsys.readouterr().err.strip()
    assert message.startswith("dcling export: ") and "\n" not in message, message
    for phrase in phrases:
        assert phrase in message, (phrase, message)
    return message


def test_export_refuses_bad_shapes_and_missing_files(capsys, tiny_nomad_checkpoint, tmp_path):
    argv = ["export", str(tiny_nomad_checkpoint), str(tmp_path / "a.bin"), "--num-goals", "0"]
    export_refusal(capsys, argv, "num_goals (0)")
    export_refusal(capsys, ["export", str(tmp_path / "missing"), str(tmp_path / "b.bin")], str(tmp_path / "missing"))
    assert sorted(p.name for p in tmp_path.iterdir()) == [], "nothing written"
    with pytest.raises(ExportError, match="dcling export"):
        load_exported(tmp_path / "missing.bin")


def test_export_force_leaves_a_users_file_and_folder_untouched(capsys, tiny_nomad_checkpoint, tmp_path):
    notes = tmp_path / "policy.bin"
    notes.write_text("my notes about the robot\n")
    argv = ["export", str(tiny_nomad_checkpoint), str(notes), "--force"]
    export_refusal(capsys, argv, str(notes), "not a serialised policy as dcling-jax writes it")
    assert notes.read_text() == "my notes about the robot\n"

    folder = tmp_path / "out.bin"
    folder.mkdir()
    argv = ["export", str(tiny_nomad_checkpoint), str(folder), "--force"]
    export_refusal(capsys, argv, str(folder), "is a directory")
    assert list(folder.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin", "policy.bin"], "no temporary left behind"


def test_load_exported_refuses_a_file_that_is_not_an_export(tmp_path):
    notes = tmp_path / "notes.bin"
    notes.write_text("my notes about the robot\n")
    with pytest.raises(ExportError, match="not a policy written by `dcling export`"):
        load_exported(notes)
    with pytest.raises(ExportError, match="is a directory"):
        load_exported(tmp_path)


@pytest.mark.parametrize("setting", [None, "off"])
def test_dcling_export_turns_on_the_user_compilation_cache_unless_off(tiny_nomad_checkpoint, tmp_path, setting):
    """A child process without the tests' JAX cache: `dcling export` points JAX at $XDG_CACHE_HOME/dcling-jax/xla
    (what it compiles next is stored there), and DCLING_COMPILATION_CACHE=off leaves the cache off."""
    script = textwrap.dedent(
        f"""
        import jax
        import jax.numpy as jnp
        from dcling_jax.cli import main
        assert main(["export", {str(tiny_nomad_checkpoint)!r}, {str(tmp_path / "policy.bin")!r}]) == 0
        jax.jit(lambda x: jnp.sin(x) * 2)(jnp.arange(3.0)).block_until_ready()
        print(jax.config.jax_compilation_cache_dir)
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "DCLING_COMPILATION_CACHE")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # the tiny program above compiles in milliseconds
    if setting:
        env["DCLING_COMPILATION_CACHE"] = setting
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    folder = tmp_path / "cache" / "dcling-jax" / "xla"
    if setting == "off":
        assert done.stdout.strip().endswith("None") and not (tmp_path / "cache").exists()
    else:
        assert done.stdout.strip().endswith(str(folder)) and any(folder.iterdir()), "nothing was cached"
