"""Scale-out on Dask: frames, reference passes and filter strips as tasks on a cluster
(docs/dask.md)."""

from .cluster import (
                      TRANSFERS,
                      BatchJob,
                      ClusterStrips,
                      FrameFailure,
                      connect,
                      read_jobfile,
                      render_on_cluster,
                      run_batch,
)

__all__ = ["TRANSFERS", "BatchJob", "ClusterStrips", "FrameFailure", "connect", "read_jobfile",
           "render_on_cluster", "run_batch"]
