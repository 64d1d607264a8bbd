"""A study's private local cluster runs with Dask's periodic work made rarer (issue 19: on
two cores it is taken from the runs): the workers and their nannies get the settings of
cosim.sweep.LOCAL_CLUSTER_CONFIG, also a worker that the nanny restarts; the process that
started the cluster keeps its own configuration."""

from __future__ import annotations

import dask
import pytest

distributed = pytest.importorskip("distributed")


def worker_settings() -> dict:
    import dask

    from cosim.sweep import LOCAL_CLUSTER_CONFIG

    return {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG}


def test_the_local_cluster_is_quiet_and_the_client_untouched() -> None:
    from cosim.sweep import LOCAL_CLUSTER_CONFIG, local_cluster

    before = {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG}
    assert before["distributed.worker.profile.enabled"] is True  # Dask's default
    cluster = local_cluster(1)
    try:
        with distributed.Client(cluster) as client:
            settings = client.run(worker_settings)
            assert list(settings.values()) == [LOCAL_CLUSTER_CONFIG]
            client.restart()  # the nanny starts a new worker process: still quiet
            assert list(client.run(worker_settings).values()) == [LOCAL_CLUSTER_CONFIG]
    finally:
        cluster.close()
    assert {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG} == before
