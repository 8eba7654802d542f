"""Scale-out on Dask: a LocalCluster of 2 worker processes on 127.0.0.1."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import synthetic_stack

pytest.importorskip("dask.distributed")

import shiftstack  # noqa: E402
from shiftstack.core.members import oidn_available  # noqa: E402
from shiftstack.distributed import ClusterStrips, connect, render_on_cluster  # noqa: E402
from shiftstack.io.exr import read_all_channels, read_channels  # noqa: E402
from shiftstack.io.stackdir import header_offset  # noqa: E402
from shiftstack.outofcore import denoise_stack_dir  # noqa: E402
from shiftstack.render import RenderJob, render_stack  # noqa: E402

SCENE = dict(frames=6, spp=4, width=40, reference_spp=24, seed=3, threads=1)


def same_stack(a, b):
    sa, sb = shiftstack.load_stack(a), shiftstack.load_stack(b)
    for name in ("color", "albedo", "normal", "depth"):
        np.testing.assert_array_equal(getattr(sa, name), getattr(sb, name), err_msg=name)
    if isinstance(sa.offsets, shiftstack.SobolOffsets):
        assert sa.offsets == sb.offsets
    else:
        np.testing.assert_array_equal(sa.offsets, sb.offsets)
    for f in sorted(a.glob("frame_*.exr")):  # the offsets their headers record, too
        assert _recorded(f) == _recorded(b / f.name) is not None
    if (a / "reference.exr").exists() or (b / "reference.exr").exists():
        ra, rb = read_channels(a / "reference.exr"), read_channels(b / "reference.exr")
        for c in "RGB":
            np.testing.assert_array_equal(ra[c], rb[c])


def _recorded(path):
    return header_offset(read_all_channels(path)[1])


@pytest.fixture(scope="module")
def client():
    with connect("local:2") as c:
        yield c


@pytest.fixture(scope="module")
def local_render(tmp_path_factory):
    d = tmp_path_factory.mktemp("local") / "stack"
    render_stack("cornell", d, progress=False, log=lambda m: None, **SCENE)
    return d


@pytest.mark.render
@pytest.mark.parametrize("transfer", ["shared", "send"])
def test_cluster_render_equals_local_render_bitwise(tmp_path, client, local_render, transfer):
    job = RenderJob("cornell", tmp_path / "stack", log=lambda m: None, **SCENE)
    summary, failures = render_on_cluster(client, job, transfer=transfer, progress=False)
    assert failures == [] and sorted(summary.rendered) == list(range(6))
    assert summary.reference == "rendered"
    same_stack(tmp_path / "stack", local_render)
    assert not list((tmp_path / "stack").glob(".*tmp*"))
    # Resume: nothing left to do.
    job = RenderJob("cornell", tmp_path / "stack", log=lambda m: None, **SCENE)
    summary, _ = render_on_cluster(client, job, transfer=transfer, progress=False)
    assert summary.rendered == [] and len(summary.skipped) == 6 and summary.reference == "skipped"


@pytest.mark.render
def test_cluster_render_with_sobol_offsets_equals_local_bitwise(tmp_path, client):
    render_stack("cornell", tmp_path / "local", offsets="sobol", progress=False,
                 log=lambda m: None, **SCENE)
    job = RenderJob("cornell", tmp_path / "stack", offsets="sobol", log=lambda m: None, **SCENE)
    summary, failures = render_on_cluster(client, job, transfer="send", progress=False)
    assert failures == [] and sorted(summary.rendered) == list(range(6))
    assert isinstance(shiftstack.load_stack(tmp_path / "stack").offsets, shiftstack.SobolOffsets)
    same_stack(tmp_path / "stack", tmp_path / "local")


@pytest.mark.parametrize("transfer", ["shared", "send"])
def test_cluster_denoise_equals_local_bitwise(tmp_path, client, transfer):
    s = synthetic_stack(k=3, h=70, w=11, seed=8)
    shiftstack.save_stack(s, tmp_path / "s")
    want = shiftstack.denoise(s, radius=2, mode="shift")
    res = denoise_stack_dir(tmp_path / "s", out=tmp_path / "o.exr", frames_out=tmp_path / "f",
                            noisy_out=tmp_path / "n.exr", tile_rows=32, radius=2,
                            runner=ClusterStrips(client, transfer), mode="shift")
    assert res.strips == 3
    ch = read_channels(tmp_path / "o.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.hdr)
    ch = read_channels(tmp_path / "f" / "frame_0002.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.frames[2])
    ch = read_channels(tmp_path / "n.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), s.average())


@pytest.mark.render
@pytest.mark.slow
def test_a_killed_worker_costs_only_its_frame(tmp_path, local_render):
    # Own cluster: one of its workers is killed while it renders.
    with connect("local:2") as c:
        job = RenderJob("cornell", tmp_path / "stack", log=lambda m: None,
                        **{**SCENE, "spp": 64, "reference_spp": None})
        pids = c.run(os.getpid)
        killed = {}

        def killer():
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                processing = c.processing()
                for addr, keys in processing.items():
                    if keys and addr in pids:
                        os.kill(pids[addr], signal.SIGKILL)
                        killed[addr] = keys
                        return
                time.sleep(0.05)

        t = threading.Thread(target=killer)
        t.start()
        summary, failures = render_on_cluster(c, job, transfer="shared", progress=False)
        t.join()
    assert killed, "no worker was killed"
    assert failures == [] and sorted(summary.rendered) == list(range(6))
    ref = tmp_path / "ref"
    render_stack("cornell", ref, progress=False, log=lambda m: None,
                 **{**SCENE, "spp": 64, "reference_spp": None})
    same_stack(tmp_path / "stack", ref)
    assert not list((tmp_path / "stack").glob(".*tmp*"))


@pytest.mark.render
def test_a_failing_frame_is_reported_and_the_rest_finish(tmp_path, monkeypatch):
    monkeypatch.setenv("SHIFTSTACK_TEST_FAIL_FRAME", "2")
    with connect("local:2") as c:  # workers inherit the environment
        job = RenderJob("cornell", tmp_path / "stack", log=lambda m: None,
                        **{**SCENE, "reference_spp": None})
        summary, failures = render_on_cluster(c, job, transfer="send", progress=False)
    assert [f.frame for f in failures] == ["frame 2"]
    assert "RenderError" in failures[0].error and "test fault" in failures[0].error
    assert sorted(summary.rendered) == [0, 1, 3, 4, 5]
    monkeypatch.delenv("SHIFTSTACK_TEST_FAIL_FRAME")
    r = subprocess.run([sys.executable, "-m", "shiftstack", "render", "cornell", "--frames", "6",
                        "--spp", "4", "--width", "40", "--seed", "3", "--render-threads", "1",
                        "--out", str(tmp_path / "stack"), "--cluster", "local:2",
                        "--no-progress"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "1 frames rendered, 5 skipped" in r.stdout


@pytest.mark.render
def test_batch_renders_many_stacks_and_reports(tmp_path):
    jobs = {"jobs": [
        {"scene": "cornell", "out": "a", "frames": 3, "spp": 2, "width": 32,
         "denoise": {"out": "denoised.exr", "png": "denoised.png", "radius": 2,
                     "mode": "shift"}},
        {"scene": "grille", "out": "b", "frames": 4, "spp": 2, "width": 32,
         "denoise": {"out": "denoised.exr", "mode": "ensemble", "members": ["average", "adaptive"],
                     "weights_out": "weights.exr"}},
        {"scene": "missing.xml", "out": "c", "frames": 2},
    ]}
    (tmp_path / "jobs.json").write_text(json.dumps(jobs))
    r = subprocess.run([sys.executable, "-m", "shiftstack", "batch", str(tmp_path / "jobs.json"),
                        "--cluster", "local:2", "--json", str(tmp_path / "summary.json"),
                        "--no-progress"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 2, r.stderr  # one job could not start
    summary = json.loads((tmp_path / "summary.json").read_text())
    by = {j["name"]: j for j in summary["jobs"]}
    assert by["a"]["status"] == "done" and by["a"]["rendered"] == 3
    assert by["b"]["status"] == "done" and by["b"]["rendered"] == 4
    assert by["c"]["status"] == "refused" and "missing.xml" in by["c"]["error"]
    assert (tmp_path / "a" / "denoised.png").is_file()
    want = shiftstack.denoise(shiftstack.load_stack(tmp_path / "a"), radius=2, mode="shift")
    ch = read_channels(tmp_path / "a" / "denoised.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.hdr)
    assert "refused" in r.stdout and "3 jobs, 1 with failures" in r.stdout
    # mode ensemble's strips on the cluster, its weights beside the stack
    want = shiftstack.denoise(shiftstack.load_stack(tmp_path / "b"), mode="ensemble",
                              members=["average", "adaptive"])
    ch = read_channels(tmp_path / "b" / "denoised.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.hdr)
    assert set(read_channels(tmp_path / "b" / "weights.exr")) == {"average", "adaptive", "chosen"}


def test_bad_cluster_specs_are_refused():
    for spec in ("local:0", "local:x"):
        with pytest.raises(ValueError, match="local:N"):
            with connect(spec):
                pass


def test_cluster_denoise_in_mode_adaptive_equals_local_bitwise(tmp_path, client):
    """The mode's wider halo (11 rows) travels with the strips to the workers."""
    s = synthetic_stack(k=4, h=75, w=13, seed=9)
    shiftstack.save_stack(s, tmp_path / "s")
    want = shiftstack.denoise(s, mode="adaptive")
    res = denoise_stack_dir(tmp_path / "s", out=tmp_path / "o.exr", tile_rows=32,
                            mode="adaptive", runner=ClusterStrips(client, "send"))
    assert res.strips == 3
    ch = read_channels(tmp_path / "o.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.hdr)


@pytest.mark.parametrize("transfer", ["send", "shared"])
def test_cluster_error_estimate_equals_local_bitwise(tmp_path, client, transfer):
    s = synthetic_stack(k=6, h=70, w=13, seed=3)
    shiftstack.save_stack(s, tmp_path / "s")
    want = shiftstack.denoise(shiftstack.load_stack(tmp_path / "s"), error=True)
    res = denoise_stack_dir(tmp_path / "s", out=tmp_path / "o.exr", error_out=tmp_path / "e.exr",
                            tile_rows=32, runner=ClusterStrips(client, transfer))
    ch = read_channels(tmp_path / "e.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.error.relative)
    assert res.error_relmse == pytest.approx(want.error.relmse, rel=1e-9)



def _ensemble_stack(h=200, w=9, k=8, seed=4):
    """Taller than a few strips with their halos, with what varies along the rows."""
    s = synthetic_stack(k=k, h=h, w=w, seed=seed)
    yy = np.arange(h)[:, None]
    s.color *= (1.0 + 0.5 * np.sin(yy / 7.0))[None, :, :, None].astype(np.float32)
    s.color[1, h // 3, w // 2] = [400.0, 300.0, 200.0]
    s.depth[3, 2 * h // 3, 1] = 50.0
    return s


def _ensemble_outputs(d, name, **kw):
    out, w, e = d / f"{name}.exr", d / f"{name}-w.exr", d / f"{name}-e.exr"
    res = denoise_stack_dir(d / "s", out=out, weights_out=w, error_out=e, mode="ensemble",
                            members=ENSEMBLE_MEMBERS, threads=1, **kw)
    return res, [read_channels(p) for p in (out, w, e)]


ENSEMBLE_MEMBERS = ["average", "adaptive", "nfor"] + (["oidn", "oidn-color"] if oidn_available()[0] else [])


@pytest.mark.parametrize("transfer", ["send", "shared"])
def test_cluster_ensemble_equals_local_strips_bitwise(tmp_path, client, transfer):
    """Mode ensemble's strips as tasks: the workers get each strip's rows with its members'
    halos and the stack-wide first pass, and give the local strips' bits."""
    shiftstack.save_stack(_ensemble_stack(), tmp_path / "s")
    local, want = _ensemble_outputs(tmp_path, "local", tile_rows=64)
    res, got = _ensemble_outputs(tmp_path, "cluster", tile_rows=64,
                                 runner=ClusterStrips(client, transfer))
    assert res.strips == local.strips == 4 and res.members == tuple(ENSEMBLE_MEMBERS)
    assert set(res.member_seconds) == {*ENSEMBLE_MEMBERS, "weights"}
    for a, b in zip(want, got):
        assert a.keys() == b.keys()
        for ch in a:
            np.testing.assert_array_equal(a[ch], b[ch], err_msg=ch)


def test_cluster_ensemble_strips_default_to_tall_ones(tmp_path, client):
    from shiftstack.outofcore.stream import ENSEMBLE_CLUSTER_ROWS

    s = synthetic_stack(k=4, h=40, w=7, seed=2)
    shiftstack.save_stack(s, tmp_path / "s")
    res = denoise_stack_dir(tmp_path / "s", out=tmp_path / "o.exr", mode="ensemble",
                            members=["average", "adaptive"], runner=ClusterStrips(client, "send"))
    assert (res.strips, res.tile_rows) == (1, ENSEMBLE_CLUSTER_ROWS)
    want = shiftstack.denoise(shiftstack.load_stack(tmp_path / "s"), mode="ensemble",
                              members=["average", "adaptive"])
    ch = read_channels(tmp_path / "o.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.hdr)


def test_cli_ensemble_on_a_local_cluster(tmp_path):
    s = synthetic_stack(k=4, h=40, w=7, seed=2)
    shiftstack.save_stack(s, tmp_path / "s")
    r = subprocess.run([sys.executable, "-m", "shiftstack", "denoise", str(tmp_path / "s"),
                        "--mode", "ensemble", "--members", "average,adaptive", "--out",
                        str(tmp_path / "o.exr"), "--cluster", "local:1", "--tile-rows", "32",
                        "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "in 2 strips of 32 rows" in r.stdout
    want = shiftstack.denoise(shiftstack.load_stack(tmp_path / "s"), mode="ensemble",
                              members=["average", "adaptive"])
    ch = read_channels(tmp_path / "o.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.hdr)


class _Data:
    """A scattered array's future: alive while someone holds it, as a Dask future."""

    def release(self):
        pass


class _Task:
    def __init__(self, fn, args, kwargs, deps):
        self.fn, self.args, self.kwargs, self.deps = fn, args, kwargs, deps

    def result(self):
        # the scheduler forgets data whose futures were all dropped: the task then fails
        assert all(d() is not None for d in self.deps), "scattered data dropped before its task ran"
        return self.fn(*[a.value if isinstance(a, _Held) else a for a in self.args], **self.kwargs)

    def release(self):
        pass


class _Held:
    def __init__(self, value):
        self.value = value


class _FakeClient:
    """Keeps only weak references to the futures it is given, as the scheduler keeps keys."""

    def __init__(self):
        self.values = {}

    def scheduler_info(self, n_workers=-1):
        return {"workers": {"w": {}}}

    def scatter(self, arrays):
        out = [_Data() for _ in arrays]
        for f, a in zip(out, arrays):
            self.values[id(f)] = a
        return out

    def submit(self, fn, *args, key=None, pure=False, retries=0, **kwargs):
        import weakref

        deps = [weakref.ref(a) for a in args if isinstance(a, _Data)]
        plain = [_Held(self.values[id(a)]) if isinstance(a, _Data) else a for a in args]
        return _Task(fn, plain, kwargs, deps)


def test_sent_strips_are_held_until_their_task_is_done(tmp_path):
    s = synthetic_stack(k=4, h=32 * 5, w=12, seed=5)
    shiftstack.save_stack(s, tmp_path / "s")
    want = shiftstack.denoise(s, mode="adaptive")
    res = denoise_stack_dir(tmp_path / "s", out=tmp_path / "o.exr", tile_rows=32,
                            mode="adaptive", runner=ClusterStrips(_FakeClient(), "send"))
    assert res.strips == 5
    ch = read_channels(tmp_path / "o.exr")
    np.testing.assert_array_equal(np.stack([ch[c] for c in "RGB"], -1), want.hdr)
