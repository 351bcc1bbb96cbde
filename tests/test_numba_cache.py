"""numba's on-disk cache across modules (soft_tube_gym/physics/_numba_cache.py)."""

from __future__ import annotations

from pathlib import Path


def test_every_kernel_module_watches_the_sources_it_inlines() -> None:
    """The material kind codes are compiled into the physics kernels, and the physics kernels
    into the task's and the shield's: each module's guard (the ``invalidate_if_stale`` line it
    runs at import, run again here with a recorder) lists those files."""
    from shields import kernels as shield_kernels
    from soft_tube_gym.envs import task
    from soft_tube_gym.physics import kernels, materials

    def watched(module) -> list[Path]:
        seen: list[list[str]] = []
        lines = Path(module.__file__).read_text().splitlines()
        guard = [ln for ln in lines if ln.startswith("invalidate_if_stale(__file__, [")]
        assert len(guard) == 1, module.__name__
        scope = {**vars(module), "invalidate_if_stale": lambda f, deps: seen.append(deps)}
        eval(guard[0], scope)  # noqa: S307 - the module's own line
        return [Path(d) for d in seen[0]]

    physics = Path(kernels.__file__)
    assert watched(kernels) == [Path(materials.__file__)]
    assert watched(task) == [physics, Path(materials.__file__)]
    assert watched(shield_kernels) == [physics, Path(materials.__file__)]


def test_numba_cache_of_an_inlining_module_is_dropped_when_a_dependency_changes(tmp_path) -> None:
    from soft_tube_gym.physics._numba_cache import invalidate_if_stale

    dep = tmp_path / "dep.py"
    mod = tmp_path / "mod.py"
    dep.write_text("x = 1\n")
    mod.write_text("y = 2\n")
    cache = tmp_path / "__pycache__"
    invalidate_if_stale(str(mod), [str(dep)])
    (cache / "mod.f-1.py311.nbi").write_text("index")
    invalidate_if_stale(str(mod), [str(dep)])  # unchanged dependency: cache kept
    assert (cache / "mod.f-1.py311.nbi").exists()
    dep.write_text("x = 3\n")
    invalidate_if_stale(str(mod), [str(dep)])  # changed: cache dropped
    assert not (cache / "mod.f-1.py311.nbi").exists()
