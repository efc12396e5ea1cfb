"""The executors: order of results, errors of jobs, Dask equal to local."""

from __future__ import annotations

import pytest

from radar_odom.errors import ConfigError
from radar_odom.executor import DaskExecutor, Executor, LocalExecutor


def _square(x: int) -> int:
    return x * x


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("job 3 failed")
    return x


@pytest.mark.parametrize("workers", [1, 2])
def test_local_executor_keeps_the_order_and_reraises(workers):
    executor = LocalExecutor(workers)
    assert isinstance(executor, Executor)
    assert executor.map(_square, range(9), progress=True) == [x * x for x in range(9)]
    with pytest.raises(ValueError, match="job 3 failed"):
        executor.map(_fail_on_three, range(6))


def test_local_executor_rejects_bad_worker_counts():
    with pytest.raises(ConfigError, match="positive integer"):
        LocalExecutor(0)


def test_dask_executor_keeps_the_order_and_reraises():
    pytest.importorskip("distributed")
    with DaskExecutor(n_workers=2) as executor:
        assert isinstance(executor, Executor)
        assert executor.map(_square, range(9)) == [x * x for x in range(9)]
        with pytest.raises(ValueError, match="job 3 failed"):
            executor.map(_fail_on_three, range(6))


def test_dask_executor_options():
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError, match="not both"):
        DaskExecutor(n_workers=2, address="tcp://127.0.0.1:1")
