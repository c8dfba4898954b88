"""dsact.compile_cache: a second run loads every compiled program from the cache and writes
the same rows; off means off; the user's own JAX cache setting wins."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import progress_rows

from dsact import compile_cache

TRAIN = ["-m", "dsact", "train", "--env", "Pendulum-v1", "--iterations", "40",
         "--eval-every", "20", "--eval-episodes", "1", "--warmup", "50", "--batch-size", "16",
         "--hidden-sizes", "16", "16", "--no-progress", "--no-tensorboard"]


def _train(out: Path, name: str, **env):
    full_env = {k: v for k, v in os.environ.items()
                if k not in ("JAX_COMPILATION_CACHE_DIR", compile_cache.ENV_VAR)}
    subprocess.run([sys.executable, *TRAIN, "--out", str(out), "--run-name", name],
                   check=True, capture_output=True, timeout=600, env={**full_env, **env})
    return out / name


def _entries(folder: Path) -> set[str]:
    return {p.name for p in folder.rglob("*-cache")} if folder.exists() else set()


@pytest.mark.slow
def test_a_second_run_loads_everything_from_the_cache_and_writes_the_same_rows(tmp_path):
    cache = tmp_path / "cache"
    first = _train(tmp_path, "first", **{compile_cache.ENV_VAR: str(cache)})
    written = _entries(cache)
    assert len(written) >= 3  # the update, acting, the helpers
    assert max((cache / n).stat().st_size for n in written) > 50_000  # the update is among them
    assert oct(cache.stat().st_mode & 0o777) == oct(0o700)
    second = _train(tmp_path, "second", **{compile_cache.ENV_VAR: str(cache)})
    assert _entries(cache) == written  # nothing compiled anew: every program came from the cache
    assert progress_rows(second) == progress_rows(first)


@pytest.mark.slow
def test_off_writes_no_cache_and_a_users_jax_cache_dir_is_kept(tmp_path):
    xdg = tmp_path / "xdg"
    _train(tmp_path, "off", XDG_CACHE_HOME=str(xdg), **{compile_cache.ENV_VAR: "off"})
    assert not (xdg / "dsact").exists()
    own = tmp_path / "own"
    _train(tmp_path, "own", XDG_CACHE_HOME=str(xdg), JAX_COMPILATION_CACHE_DIR=str(own))
    assert not (xdg / "dsact").exists() and _entries(own)
    _train(tmp_path, "default", XDG_CACHE_HOME=str(xdg))  # the default: per machine under XDG
    assert _entries(xdg / "dsact" / "jax" / compile_cache.machine_tag())


def test_the_default_folder_is_per_machine_under_the_cache_home(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    tag = compile_cache.machine_tag()
    assert tag == compile_cache.machine_tag() and tag.split("-")[0]
    assert compile_cache.default_dir() == tmp_path / "dsact" / "jax" / tag


@pytest.mark.slow
def test_the_benchmark_times_a_cold_and_a_cached_run_per_round():
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "compile_cache.py"
    out = subprocess.run([sys.executable, str(script), "--iterations", "300", "--rounds", "1",
                          "--json"], check=True, capture_output=True, text=True, timeout=600)
    res = json.loads(out.stdout.splitlines()[-1])
    assert len(res["rounds"]) == 1 and set(res["rounds"][0]) == {
        "cold_wall_s", "cold_cpu_s", "cached_wall_s", "cached_cpu_s"}
    assert all(v > 0 for v in res["rounds"][0].values())
    assert res["wall_ratio"] > 0 and res["cpu_ratio"] > 0


@pytest.mark.slow
def test_the_startup_benchmark_times_each_part_against_another_source(tmp_path):
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "startup.py"
    src = Path(__file__).resolve().parents[1] / "src"
    out = subprocess.run([sys.executable, str(script), "--rounds", "1", "--against", str(src),
                          "--json"], check=True, capture_output=True, text=True, timeout=600)
    res = json.loads(out.stdout.splitlines()[-1])
    for name in ("this", "against"):
        parts = res[name]
        assert all(parts[k] > 0 for k in ("import_s", "construct_s", "warmup_s", "first_update_s",
                                          "policy_load_s", "first_action_s"))
        # one round: the medians are that round's parts, and the clock's part is their sum
        assert abs(parts["to_first_update_s"] - parts["warmup_s"] - parts["first_update_s"]) < 0.01
    assert set(res["ratio"]) == set(res["this"]) and all(v > 0 for v in res["ratio"].values())
    bad = subprocess.run([sys.executable, str(script), "--against", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no dsact trainer there" in bad.stderr
