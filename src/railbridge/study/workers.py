"""The set-up of the workers of the LocalCluster a study starts, as a Dask worker plugin.

Imported only where a study runs (it imports ``distributed``): a plugin registered with
the scheduler also runs in every worker that joins later, such as one the nanny restarts
after a crash, where a call on the workers present (``Client.run``) would not.
"""

from __future__ import annotations

from distributed import WorkerPlugin

__all__ = ["PrepareWorker"]


class PrepareWorker(WorkerPlugin):
    """Runs :func:`railbridge.study.runner._prepare_worker` in each worker as it starts."""

    name = "railbridge-prepare-worker"

    def setup(self, worker) -> None:
        from .runner import _prepare_worker

        _prepare_worker()
