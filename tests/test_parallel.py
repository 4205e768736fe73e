"""ufsmm_sim.parallel: the same records, in input order, inline, on a local process pool and
on Ray; bad settings are clear errors."""

from __future__ import annotations

import os

import numpy as np
import pytest

from ufsmm_sim.errors import ConfigError
from ufsmm_sim.parallel import TaskPool, available_cores, map_tasks


def seeded_record(item: tuple[int, int]) -> dict:
    """A task as the campaign runner writes them: config and seed in, plain record out."""
    seed, n = item
    rng = np.random.default_rng(seed)
    x = rng.normal(size=n)
    return {"seed": seed, "mean": float(x.mean()), "pid": os.getpid()}


def failing(item: int) -> int:
    if item == 3:
        raise ValueError(f"task {item} failed")
    return item


ITEMS = [(s, 50 + 10 * s) for s in range(7)]


def _expected():
    return [
        {"seed": s, "mean": float(np.random.default_rng(s).normal(size=n).mean())} for s, n in ITEMS
    ]


def _strip(recs):
    return [{k: v for k, v in r.items() if k != "pid"} for r in recs]


def test_inline_and_pool_give_the_same_records_in_input_order():
    inline = map_tasks(seeded_record, ITEMS, workers=1)
    assert _strip(inline) == _expected()
    assert {r["pid"] for r in inline} == {os.getpid()}
    pooled = map_tasks(seeded_record, ITEMS, workers=2)
    assert _strip(pooled) == _expected()
    assert os.getpid() not in {r["pid"] for r in pooled}  # really other processes


def test_pool_is_reusable_and_reports_progress():
    seen = []
    with TaskPool(workers=2) as pool:
        assert pool.kind == "processes" and pool.parallelism == 2
        a = pool.map(seeded_record, ITEMS[:3], progress=lambda d, t: seen.append((d, t)))
        b = pool.map(seeded_record, ITEMS[3:])
    assert _strip(a + b) == _expected()
    assert seen[-1] == (3, 3) and [d for d, _ in seen] == [1, 2, 3]
    assert map_tasks(seeded_record, [], workers=2) == []


def test_default_workers_is_every_available_core():
    with TaskPool() as pool:
        assert pool.workers == available_cores() >= 1


def test_a_failing_task_raises_its_exception():
    with pytest.raises(ValueError, match="task 3 failed"):
        map_tasks(failing, range(6), workers=2)
    with pytest.raises(ValueError, match="task 3 failed"):
        map_tasks(failing, range(6), workers=1)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_bad_workers_are_config_errors(bad):
    with pytest.raises(ConfigError, match="workers"):
        map_tasks(seeded_record, ITEMS, workers=bad)


@pytest.mark.slow
def test_ray_gives_the_same_records_as_the_pool():
    ray = pytest.importorskip("ray", reason="the Ray path needs the 'ray' package")
    here = os.path.dirname(os.path.abspath(__file__))
    # Ray's workers import this module by the name pytest gave it (tests/ on the path)
    env = {"PYTHONPATH": os.pathsep.join([here, os.path.dirname(here)])}
    ray.init(
        num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": env}
    )
    try:
        # an initialised Ray is used and left open for its owner
        recs = map_tasks(seeded_record, ITEMS, ray_address="auto")
        assert ray.is_initialized()
        with TaskPool(ray_address="auto") as pool:
            assert pool.kind == "ray" and pool.parallelism == 2
            again = pool.map(seeded_record, ITEMS, progress=lambda d, t: None)
    finally:
        ray.shutdown()
    assert _strip(recs) == _expected() == _strip(again)
    assert os.getpid() not in {r["pid"] for r in recs}


def test_missing_ray_or_bad_address_is_a_config_error():
    try:
        import ray  # noqa: F401
    except ModuleNotFoundError:
        with pytest.raises(ConfigError, match="Ray is not installed"):
            TaskPool(ray_address="auto")
        return
    with pytest.raises(ConfigError, match="ray_address"):
        TaskPool(ray_address="")
