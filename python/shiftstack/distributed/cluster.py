"""Scale-out on Dask (`dask.distributed`): frames, reference passes and filter strips as
tasks on a cluster.

- `--cluster local[:N]` starts a `LocalCluster` of N worker processes (one thread each: a
  worker renders one frame at a time, with all the cores Mitsuba finds) on 127.0.0.1;
  `--cluster ADDRESS` connects to a running scheduler (`dask scheduler`, `dask worker`).
- Frames travel in one of two ways (`transfer`): `shared`, where the workers write each frame
  file atomically into the stack directory (which they must see under the same path), or
  `send`, where workers return the pixels and the client writes them. Either way the client
  keeps the manifest, so the rules of a local render hold: atomic frames, resume, one seed
  per frame, a progress bar fed by finished tasks.
- A worker that dies costs only its task: the scheduler runs it again elsewhere (up to
  Dask's `distributed.scheduler.allowed-failures`, 3 by default). A task that raises (a scene
  error) is retried `retries` times, then reported with its error; the other frames go on.
- Every worker renders with the variant (and Mitsuba thread count) the client chose, so a
  stack never mixes variants. With one Mitsuba thread per worker (`--render-threads 1`)
  frames are bitwise those of a local render with one thread; with more, Mitsuba's own
  film accumulation makes any two renders, local or not, agree only to float rounding.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ..errors import RenderError, ShiftstackError, StackFormatError, missing_extra
from ..io.atomic import remove_stale_temporaries
from ..io.stackdir import frame_file_name, write_frame
from ..outofcore import StackFiles, Strip, denoise_stack_dir, filter_strip, filter_strip_from_files
from ..outofcore.ensemble_strips import StripWork, ensemble_strip, ensemble_strip_from_files
from ..render import RenderJob, make_renderer
from ..render.base import FrameOffset

__all__ = ["TRANSFERS", "connect", "render_on_cluster", "BatchJob", "run_batch", "ClusterStrips",
           "FrameFailure"]

TRANSFERS = ("shared", "send")
#: A batch job's denoise outputs: file names, relative to the job's stack directory.
BATCH_OUTPUTS = ("out", "png", "noisy_png", "noisy_out", "error_out", "weights_out")
#: Retries of a task that raised, before its frame is reported as failed.
RETRIES = 2
# Test hook: workers fail this frame, as a scene error would.
_FAIL_FRAME = "SHIFTSTACK_TEST_FAIL_FRAME"


def _client_class() -> Any:
    # Imported here: dask is an optional dependency, needed only with --cluster.
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as e:
        raise missing_extra("cluster", "--cluster (dask.distributed)", e) from None
    return Client, LocalCluster


@contextlib.contextmanager
def connect(spec: str) -> Iterator[Any]:
    """A `dask.distributed.Client` for `local`, `local:N` or a scheduler address."""
    Client, LocalCluster = _client_class()
    if spec == "local" or spec.startswith("local:"):
        n = os.cpu_count() or 1
        if spec.startswith("local:"):
            try:
                n = int(spec[6:])
            except ValueError:
                n = 0
            if n < 1:
                raise ValueError(f"--cluster {spec!r}: expected local:N with N >= 1 workers")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=":0")
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
            cluster.close()
    else:
        try:
            client = Client(spec, timeout=30)
        except OSError as e:
            raise ShiftstackError(f"--cluster {spec}: cannot reach the scheduler ({e})") from None
        try:
            yield client
        finally:
            client.close()


# ---------------------------------------------------------------------------------------
# Tasks: top-level functions, run in the workers.

_RENDERERS: dict[tuple[Any, ...], Any] = {}


def _renderer(spec: dict[str, Any]) -> Any:
    """The worker's renderer for a scene, loaded once per process."""
    key = (spec["renderer"], spec["scene"], spec["width"], spec["height"], spec["variant"],
           spec["threads"], spec["pixel_filter"])
    if key not in _RENDERERS:
        variant = spec["variant"] if spec["renderer"] == "mitsuba" else "auto"
        _RENDERERS[key] = make_renderer(spec["renderer"], spec["scene"], width=spec["width"],
                                        height=spec["height"], variant=variant,
                                        threads=spec["threads"],
                                        pixel_filter=spec["pixel_filter"])
    return _RENDERERS[key]


def render_frame_task(spec: dict[str, Any], k: int, offset: FrameOffset, spp: int,
                      seeds: list[int], out: str | None,
                      recorded: tuple[float, float] | int | None = None) -> dict[str, Any]:
    """Renders frame k. With `out` (shared filesystem) writes it there atomically, with
    `recorded` (the offset as the manifest records it) in its header, and returns its
    timing; else returns the pixels too."""
    if os.environ.get(_FAIL_FRAME) == str(k):
        raise RenderError(f"test fault in frame {k} ({_FAIL_FRAME})")
    r = _renderer(spec)
    t = time.perf_counter()
    fr = r.render_frame(offset, spp, seeds)
    seconds = time.perf_counter() - t
    if out is None:
        return {"k": k, "seconds": seconds, "frame": fr}
    d = Path(out)
    if not d.is_dir():
        raise RenderError(f"this worker does not see the stack directory {out} (use --transfer send)")
    write_frame(d / frame_file_name(k), fr.color, fr.albedo, fr.normal, fr.depth, recorded,
                spec["sobol_seed"])
    return {"k": k, "seconds": seconds, "frame": None}


def render_pass_task(spec: dict[str, Any], k: int, offset: FrameOffset, n: int,
                     seeds: list[int]) -> tuple[int, np.ndarray]:
    """One pass of the reference: `n` samples at frame k's offset (always sent back)."""
    return k, _renderer(spec).render_color(offset, n, seeds)


class ClusterStrips:
    """A `StripRunner` whose strips are tasks on the cluster of `client`, a bounded number in
    flight (this process never holds more than that many strips): read here and sent
    (`transfer="send"`), or read by the workers from the same path (`"shared"`). The result
    is bitwise the local one. `ensemble` does the same for mode ensemble's strips."""

    def __init__(self, client: Any, transfer: str = "send") -> None:
        self.client, self.transfer = client, _check_transfer(transfer)

    def __call__(self, files: StackFiles, strips: list[Strip], params: dict[str, Any],
                 average: bool, keep_frames: bool,
                 error: bool = False) -> Iterator[dict[str, Any]]:
        def submit(i: int, key: str) -> tuple[Any, list[Any]]:
            if self.transfer == "shared":
                return self.client.submit(filter_strip_from_files, str(files.dir.resolve()),
                                          strips[i], params, average, keep_frames, error,
                                          key=key, pure=False, retries=1), []
            arrays = self.client.scatter(list(files.read(*strips[i].rows)))
            return self.client.submit(filter_strip, *arrays, files.offsets, strips[i], params,
                                      average, keep_frames=keep_frames, error=error,
                                      crops=files.crops, key=key, pure=False, retries=1), arrays

        return self._ordered(len(strips), "strip", submit)

    def ensemble(self, files: StackFiles, work: StripWork,
                 plan: list[tuple[int, int]]) -> Iterator[dict[str, Any]]:
        """Mode ensemble's strips as tasks (`outofcore.ensemble_strips`), in order."""
        def submit(i: int, key: str) -> tuple[Any, list[Any]]:
            if self.transfer == "shared":
                return self.client.submit(ensemble_strip_from_files, str(files.dir.resolve()),
                                          work, plan[i], key=key, pure=False, retries=1), []
            arrays = self.client.scatter(list(files.read(*work.rows(plan[i])[1])))
            return self.client.submit(ensemble_strip, *arrays, work, plan[i], key=key,
                                      pure=False, retries=1), arrays

        return self._ordered(len(plan), "ensemble-strip", submit)

    def _ordered(self, count: int, name: str,
                 submit: Callable[[int, str], tuple[Any, list[Any]]]) -> Iterator[dict[str, Any]]:
        """The results of tasks 0..count-1 in order, a window of them in flight."""
        client = self.client
        window = max(2, len(client.scheduler_info(n_workers=-1).get("workers", {})) + 1)
        token = os.urandom(4).hex()
        futures: list[Any] = []
        # the scattered strips, held until their task is done: a future dropped here lets the
        # scheduler forget the data before the task has read it ("lost dependencies")
        scattered: dict[int, list[Any]] = {}

        def start(i: int) -> None:
            future, arrays = submit(i, f"{name}-{i}-{token}")
            futures.append(future)
            scattered[i] = arrays

        for i in range(min(window, count)):
            start(i)
        for i in range(count):
            res = futures[i].result()
            futures[i].release()
            futures[i] = None
            for f in scattered.pop(i, []):
                f.release()
            if i + window < count:
                start(i + window)
            yield res


# ---------------------------------------------------------------------------------------
# The client side.


@dataclass
class FrameFailure:
    job: str
    frame: str
    error: str


def _spec(job: Any) -> dict[str, Any]:
    scene = job.scene
    if not isinstance(scene, (str, os.PathLike)):
        raise ValueError("a cluster render needs a scene file or a built-in scene name, "
                         f"not a {type(scene).__name__}")
    scene = str(scene)
    if Path(scene).is_file():
        scene = str(Path(scene).resolve())  # workers resolve it against their own folder
    r = job.renderer
    return {"renderer": job.renderer_name, "scene": scene, "width": r.width, "height": r.height,
            "variant": r.choice.variant, "threads": r.threads,
            "pixel_filter": job.plan.pixel_filter, "sobol_seed": job.sobol_seed}


def _check_transfer(transfer: str) -> str:
    if transfer not in TRANSFERS:
        raise ValueError(f"transfer must be one of {', '.join(TRANSFERS)}, got {transfer!r}")
    return transfer


def _submit_job(client: Any, job: Any, transfer: str, name: str) -> dict[Any, tuple[str, Any]]:
    """Submits every missing frame and reference pass of `job`; future -> (kind, index)."""
    spec = _spec(job)
    out = str(job.out.resolve()) if transfer == "shared" else None
    token = os.urandom(4).hex()  # keys are unique per run: a rerun must not reuse results
    futures: dict[Any, tuple[str, Any]] = {}
    for k in job.todo:
        f = client.submit(render_frame_task, spec, k, job.frame_offset(k),
                          job.spp, job.seeds(k), out, job.recorded_offset(k),
                          key=f"{name}-frame-{k}-{token}",
                          retries=RETRIES, pure=False)
        futures[f] = ("frame", k)
    if job.ref_needed:
        for k, n, seeds in job.reference_passes():
            f = client.submit(render_pass_task, spec, k, job.frame_offset(k),
                              n, seeds, key=f"{name}-reference-{k}-{token}", retries=RETRIES,
                              pure=False)
            futures[f] = ("reference", k)
    return futures


def _remove_stale_temporaries(job: Any) -> None:
    """Temporary files of workers killed mid-write (never a finished frame)."""
    for k in range(job.frames):
        remove_stale_temporaries(job.out / frame_file_name(k))


def _collect(client: Any, jobs: dict[str, tuple[Any, dict[Any, tuple[str, Any]]]], bar: Any,
             log: Any) -> list[FrameFailure]:
    """Consumes finished tasks of every job as they come: frames are recorded at once, a
    job's reference once all its passes are in."""
    from dask.distributed import as_completed  # optional dependency, as in `_client_class`

    owner = {f: name for name, (_, futs) in jobs.items() for f in futs}
    passes: dict[str, list[tuple[int, np.ndarray]]] = {name: [] for name in jobs}
    wanted = {name: sum(1 for kind, _ in futs.values() if kind == "reference")
              for name, (_, futs) in jobs.items()}
    failures = []
    for fut in as_completed(list(owner)):
        name = owner[fut]
        job, futs = jobs[name]
        kind, k = futs[fut]
        try:
            result = fut.result()
        except Exception as e:  # the task's own error, after its retries
            what = f"frame {k}" if kind == "frame" else f"reference pass {k}"
            failures.append(FrameFailure(name, what, f"{type(e).__name__}: {e}"))
            log(f"{name}: {what} failed: {type(e).__name__}: {e}")
            bar.update(1)
            continue
        if kind == "frame":
            job.frame_finished(k, result["frame"], result["seconds"])
        else:
            passes[name].append(result)
            if len(passes[name]) == wanted[name]:
                job.reference_finished(passes[name])
        bar.update(1)
        fut.release()
    return failures


def render_on_cluster(client: Any, job: Any, *, transfer: str = "shared", progress: bool = True
                      ) -> tuple[Any, list[FrameFailure]]:
    """Renders `job` (a `render.RenderJob`) on the cluster; returns its summary and the
    frames that failed after their retries."""
    transfer = _check_transfer(transfer)
    name = job.out.name or "stack"
    futs = _submit_job(client, job, transfer, name)
    bar = _bar(len(futs), progress, "render")
    try:
        failures = _collect(client, {name: (job, futs)}, bar, job.log)
    finally:
        bar.close()
        _remove_stale_temporaries(job)
    return job.finish(), failures


def _bar(total: int, enabled: bool, desc: str) -> Any:
    return tqdm(total=total, unit="task", desc=desc, disable=not enabled or total == 0,
                file=sys.stderr, dynamic_ncols=True)


# ---------------------------------------------------------------------------------------
# Batches: many stacks at once.


@dataclass
class BatchJob:
    """One entry of a job file."""

    scene: str
    out: str
    frames: int = 16
    spp: int = 4
    offsets: str = "hammersley"
    width: int | None = None
    height: int | None = None
    seed: int = 0
    reference_spp: int | None = None
    variant: str = "auto"
    pixel_filter: str = "scene"
    denoise: dict[str, Any] | None = None
    name: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


_JOB_KEYS = {"scene", "out", "frames", "spp", "offsets", "width", "height", "seed",
             "reference_spp", "variant", "pixel_filter", "denoise", "name"}


def read_jobfile(path: str | os.PathLike[str]) -> list[BatchJob]:
    """A JSON job file: {"jobs": [{"scene": ..., "out": ..., ...}, ...]}; relative paths are
    taken from the job file's folder."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise StackFormatError(f"{p}: not a readable JSON job file ({e})") from None
    if not isinstance(data, dict) or not isinstance(data.get("jobs"), list) or not data["jobs"]:
        raise StackFormatError(f"{p}: expected an object with a non-empty list 'jobs'")
    jobs = []
    names: set[str] = set()
    for i, raw in enumerate(data["jobs"]):
        where = f"{p}: jobs[{i}]"
        if not isinstance(raw, dict) or not isinstance(raw.get("scene"), str) \
                or not isinstance(raw.get("out"), str):
            raise StackFormatError(f"{where}: needs 'scene' and 'out' strings")
        unknown = sorted(set(raw) - _JOB_KEYS)
        if unknown:
            raise StackFormatError(f"{where}: unknown key(s) {', '.join(unknown)}")
        if raw.get("denoise") is not None and not isinstance(raw["denoise"], dict):
            raise StackFormatError(f"{where}: 'denoise' must be an object")
        job = BatchJob(**raw)
        scene = p.parent / job.scene
        if scene.is_file():
            job.scene = str(scene)
        job.out = str(p.parent / job.out)
        job.name = job.name or Path(job.out).name
        if job.name in names:
            raise StackFormatError(f"{where}: name {job.name!r} is used twice")
        names.add(job.name)
        jobs.append(job)
    return jobs


def run_batch(client: Any, jobs: list[BatchJob], *, transfer: str = "shared",
              progress: bool = True, log: Any = None, threads: int | None = None
              ) -> dict[str, Any]:
    """Renders every job's frames together (the cluster stays busy across stacks), then
    denoises the jobs that ask for it, strips as tasks. Returns a summary."""
    transfer = _check_transfer(transfer)
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    planned: dict[str, tuple[Any, dict[Any, tuple[str, Any]]]] = {}
    summary: dict[str, Any] = {"jobs": []}
    refused = []
    for bj in jobs:
        try:
            job = RenderJob(bj.scene, bj.out, frames=bj.frames, spp=bj.spp, offsets=bj.offsets,
                            width=bj.width, height=bj.height, seed=bj.seed, variant=bj.variant,
                            reference_spp=bj.reference_spp, threads=threads,
                            pixel_filter=bj.pixel_filter, log=lambda m, n=bj.name: log(f"{n}: {m}"))
        except (ShiftstackError, ValueError, OSError) as e:
            refused.append((bj, str(e)))
            log(f"{bj.name}: not started: {e}")
            continue
        planned[bj.name] = (job, _submit_job(client, job, transfer, bj.name))
    total = sum(len(f) for _, f in planned.values())
    bar = _bar(total, progress, "batch")
    try:
        failures = _collect(client, planned, bar, log)
    finally:
        bar.close()
        for job, _ in planned.values():
            _remove_stale_temporaries(job)
    for bj in jobs:
        row: dict[str, Any] = {"name": bj.name, "out": bj.out}
        ref = next((e for b, e in refused if b is bj), None)
        if ref is not None:
            summary["jobs"].append(row | {"status": "refused", "error": ref})
            continue
        job, _ = planned[bj.name]
        s = job.finish()
        fails = [f for f in failures if f.job == bj.name]
        row |= {"rendered": len(s.rendered), "skipped": len(s.skipped), "failed":
                [f"{f.frame}: {f.error}" for f in fails], "reference": s.reference,
                "status": "failed" if fails else "done"}
        if bj.denoise and not fails:
            d = dict(bj.denoise)
            params: dict[str, Any] = {k: d.pop(k) for k in list(d) if k not in BATCH_OUTPUTS}
            paths: dict[str, Any] = {k: str(Path(bj.out) / v) if not os.path.isabs(v) else v
                                     for k, v in d.items()}
            res = denoise_stack_dir(bj.out, runner=ClusterStrips(client, transfer), **paths,
                                    **params)
            row["denoised"] = {**paths, "seconds": round(res.seconds, 2)}
        summary["jobs"].append(row)
    summary["failed"] = sum(1 for r in summary["jobs"] if r["status"] != "done")
    return summary
