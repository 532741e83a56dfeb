"""Every service process gets the allocator setting that keeps a long run's memory flat, unless the user set one."""

from langcost.stack.compose import SERVICE_PROCESS_ENV
from langcost.stack.launch import LocalStack


def test_local_services_get_two_malloc_arenas_unless_told_otherwise(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv("MALLOC_ARENA_MAX", raising=False)
    stack = LocalStack(tmp_path, envs=2)
    for name in ("router", "sim", "perception", "inference", "control"):
        assert stack._env(name)["MALLOC_ARENA_MAX"] == SERVICE_PROCESS_ENV["MALLOC_ARENA_MAX"] == "2"
    monkeypatch.setenv("MALLOC_ARENA_MAX", "8")
    assert stack._env("control")["MALLOC_ARENA_MAX"] == "8"


def test_the_image_sets_it_too() -> None:
    from pathlib import Path

    dockerfile = (Path(__file__).resolve().parents[2] / "Dockerfile").read_text()
    assert "MALLOC_ARENA_MAX=2" in dockerfile


def test_a_franka_stack_runs_the_model_shipped_for_its_camera(tmp_path) -> None:
    franka = LocalStack(tmp_path, envs=2, world="franka")
    assert franka._env("inference")["LC_INFERENCE_WORLD"] == "franka"
    assert franka._env("perception")["LC_PERCEPTION_ARM"] == "franka"
    assert LocalStack(tmp_path, envs=2)._env("inference")["LC_INFERENCE_WORLD"] == "2d"
