"""The GPU path (`device="gpu"`): mode adaptive's window sums on a wgpu adapter, against the
CPU core; where the device comes from (auto, cpu, gpu, $SHIFTSTACK_DEVICE) and what a
missing one does.

The comparisons need an adapter: Mesa's lavapipe on machines without a graphics card
(`make gpu-drivers`). Without one they skip, unless SHIFTSTACK_GPU_TESTS=require (as
`make test` sets once it has installed lavapipe)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import shiftstack
from shiftstack.core.device import DEVICE_ENV, adapters, place
from shiftstack.io.exr import read_channels

from conftest import shipped_scenes, synthetic_stack
from reference import reference_adaptive


def _have_adapter() -> bool:
    found = bool(adapters())
    if not found and os.environ.get("SHIFTSTACK_GPU_TESTS") == "require":
        pytest.fail("SHIFTSTACK_GPU_TESTS=require, but wgpu finds no adapter")
    return found


needs_adapter = pytest.mark.skipif(not _have_adapter(), reason="no wgpu adapter (install Mesa's "
                                   "lavapipe: make gpu-drivers)")


def _close(cpu, gpu, stack):
    """The same candidate on 99% of pixels, the result within 1e-4 where it is the same, and
    where it is not, a tie: the two candidates' smoothed scores by the float64 reference
    within 1e-3 of the pixel's largest."""
    same = cpu.choice == gpu.choice
    assert same.mean() >= 0.99
    np.testing.assert_allclose(gpu.hdr[same], cpu.hdr[same], rtol=1e-4, atol=1e-6)
    if same.all():
        return
    crops = None if stack.crops is None else stack.crops.tolist()
    score = reference_adaptive(stack.color, stack.albedo, stack.normal, stack.depth,
                               crops=crops)["score"]
    ys, xs = np.nonzero(~same)
    a, b = score[cpu.choice[ys, xs], ys, xs], score[gpu.choice[ys, xs], ys, xs]
    scale = np.abs(score[:, ys, xs]).max(axis=0)
    assert (np.abs(a - b) <= 1e-3 * scale + 1e-9).all(), list(zip(ys, xs, a, b))


@needs_adapter
@pytest.mark.parametrize("k,h,w", [(1, 9, 11), (4, 20, 31), (16, 17, 23)])
def test_the_gpu_equals_the_cpu(k, h, w):
    s = synthetic_stack(k=k, h=h, w=w, seed=k)
    cpu = shiftstack.denoise(s, device="cpu")
    gpu = shiftstack.denoise(s, device="gpu")
    assert cpu.device == "cpu" and gpu.device.startswith("gpu: ")
    _close(cpu, gpu, s)
    assert (gpu.nonfinite, gpu.nonfinite_aux) == (cpu.nonfinite, cpu.nonfinite_aux)


@needs_adapter
def test_a_stack_with_windows_on_the_gpu_equals_the_cpu():
    """Per-pixel frame counts are the CPU's preparation; the card filters the same planes
    (modes adaptive and noshift)."""
    s = synthetic_stack(k=6, h=18, w=20, seed=5)
    crops = np.array([[0, 0, 20, 18]] * 4 + [[3, 2, 14, 12]] * 2)
    s = shiftstack.Stack(s.color, s.albedo, s.normal, s.depth, s.offsets, crops=crops)
    _close(shiftstack.denoise(s, device="cpu"), shiftstack.denoise(s, device="gpu"), s)
    cpu, gpu = (shiftstack.denoise(s, mode="noshift", device=d) for d in ("cpu", "gpu"))
    np.testing.assert_allclose(gpu.hdr, cpu.hdr, rtol=1e-4, atol=1e-6)


@needs_adapter
def test_out_of_core_on_the_gpu_equals_the_cpu(tmp_path):
    s = synthetic_stack(k=4, h=70, w=19, seed=5)
    shiftstack.save_stack(s, tmp_path / "stack")
    outs = {}
    for device in ("cpu", "gpu"):
        out = tmp_path / f"{device}.exr"
        r = subprocess.run([sys.executable, "-m", "shiftstack", "denoise", tmp_path / "stack",
                            "--out", out, "--device", device, "--tile-rows", "32",
                            "--no-progress"], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        assert f"on {device}" in r.stdout and "3 strips" in r.stdout, r.stdout
        ch = read_channels(out)
        outs[device] = np.stack([ch["R"], ch["G"], ch["B"]], -1)
    cpu = shiftstack.denoise(s, device="cpu")
    np.testing.assert_array_equal(outs["cpu"], cpu.hdr)
    gpu = shiftstack.denoise(s, device="gpu")
    np.testing.assert_array_equal(outs["gpu"], gpu.hdr)  # strips give the same bits
    _close(cpu, gpu, s)


def test_auto_never_takes_a_software_adapter(monkeypatch):
    monkeypatch.delenv(DEVICE_ENV, raising=False)
    hardware = any(kind == "hardware" for _, _, kind in adapters())
    r = shiftstack.denoise(synthetic_stack(k=4))
    assert r.device.startswith("gpu: ") == hardware
    assert "software" not in r.device
    assert "software" not in shiftstack.denoise(synthetic_stack(k=4), mode="shift").device


def test_the_environment_sets_the_default(monkeypatch):
    monkeypatch.setenv(DEVICE_ENV, "cpu")
    assert shiftstack.denoise(synthetic_stack(k=2)).device == "cpu"
    monkeypatch.setenv(DEVICE_ENV, "quantum")
    with pytest.raises(ValueError, match=r"\$SHIFTSTACK_DEVICE must be one of auto, cpu, gpu"):
        shiftstack.denoise(synthetic_stack(k=2))
    with pytest.raises(ValueError, match="device must be one of"):
        shiftstack.denoise(synthetic_stack(k=2), device="tpu")


def test_an_unknown_mode_is_refused_before_any_device_is_opened():
    with pytest.raises(ValueError, match="mode must be one of adaptive, shift, noshift"):
        place("gpu", "nlm")


@needs_adapter
@pytest.mark.parametrize("mode,k", [("shift", 4), ("shift", 16), ("noshift", 4)])
def test_the_papers_modes_on_the_gpu_equal_the_cpu(mode, k):
    s = synthetic_stack(k=k, h=17, w=21, seed=k)
    cpu = shiftstack.denoise(s, mode=mode, radius=2, device="cpu")
    gpu = shiftstack.denoise(s, mode=mode, radius=2, device="gpu")
    assert gpu.device.startswith("gpu: ")
    for a, b in ((cpu.hdr, gpu.hdr), (cpu.ldr, gpu.ldr)):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6)
    if mode == "shift":
        np.testing.assert_allclose(gpu.frames, cpu.frames, rtol=1e-4, atol=1e-6)


@needs_adapter
@pytest.mark.parametrize("k", [1, 4, 16])
def test_mode_shift_with_per_pixel_offsets_on_the_gpu_equals_the_cpu(k):
    s = synthetic_stack(k=k, h=13, w=15, seed=3 * k, offsets="sobol")
    cpu = shiftstack.denoise(s, mode="shift", radius=2, device="cpu")
    gpu = shiftstack.denoise(s, mode="shift", radius=2, device="gpu")
    assert gpu.device.startswith("gpu: ")
    for a, b in ((cpu.hdr, gpu.hdr), (cpu.ldr, gpu.ldr), (cpu.frames, gpu.frames)):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6)
    # The per-pixel offsets matter: the same frames with their shared offsets differ.
    shared = shiftstack.denoise(synthetic_stack(k=k, h=13, w=15, seed=3 * k), mode="shift", radius=2,
                                device="cpu")
    if k > 1:
        assert np.abs(shared.hdr - cpu.hdr).max() > 1e-3


def test_no_adapter_is_exit_2_and_writes_nothing(tmp_path):
    s = synthetic_stack(k=4)
    shiftstack.save_stack(s, tmp_path / "stack")
    out = tmp_path / "den.exr"
    out.write_bytes(b"earlier")
    # No Metal on Linux (nor Vulkan on macOS): wgpu then finds no adapter at all.
    env = dict(os.environ, WGPU_BACKEND="metal" if sys.platform != "darwin" else "vulkan")
    r = subprocess.run([sys.executable, "-m", "shiftstack", "denoise", tmp_path / "stack",
                        "--out", out, "--device", "gpu", "--no-progress"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "--device gpu" in r.stderr and "no GPU adapter" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert out.read_bytes() == b"earlier"
    r = subprocess.run([sys.executable, "-m", "shiftstack", "denoise", tmp_path / "stack",
                        "--out", out, "--device", "auto", "--no-progress"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "on cpu" in r.stdout and r.stderr.strip() == "", r.stderr


def test_oidn_through_its_buffers_equals_its_one_call():
    pyoidn = pytest.importorskip("pyoidn")
    from shiftstack.bench.gpu import oidn_timed

    s = synthetic_stack(k=4, h=24, w=31)
    color = np.ascontiguousarray(s.average())
    albedo = np.ascontiguousarray(s.albedo.mean(0, dtype=np.float32))
    normal = np.ascontiguousarray(s.normal.mean(0, dtype=np.float32))
    timed = oidn_timed(color, albedo, normal, pyoidn.OIDN_DEVICE_TYPE_CPU, repeats=1)
    want = pyoidn.denoise(color, albedo=albedo, normal=normal, hdr=True, quality="high")
    np.testing.assert_allclose(timed["output"], want, rtol=1e-5, atol=1e-6)
    assert all(timed[k] >= 0 for k in ("upload", "execute", "readback"))


@needs_adapter
def test_the_gpu_bench_times_every_row(tmp_path):
    out = tmp_path / "gpu.json"
    r = subprocess.run([sys.executable, "-m", "shiftstack", "bench", "--device", "gpu",
                        "--gpu-sizes", "40x24,48x32", "--gpu-frames", "2,4", "--quick",
                        "--with-cpu", "--json", out], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    import json

    res = json.loads(out.read_text())
    assert res["device"].startswith("gpu: ")
    modes = ("adaptive", "shift", "noshift")
    assert [(row["width"], row["frames"], row["mode"]) for row in res["rows"]] == [
        (w, k, m) for w in (40, 48) for k in (2, 4) for m in modes]
    for row in res["rows"]:
        assert "error" not in row, row
        assert set(row["steps"]) == {"prepare", "upload", "kernel", "readback", "finish"}
        assert row["bands"] == 1  # images this small fit one band
        # the stack's rows or the planes, and the output, at least
        assert row["card_bytes"] > 4 * row["width"] * row["height"] * 4
        # the card's clock where it has one (lavapipe does), and the rate it gives
        assert (row["on_card"] is None) == ("weights_per_s_on_card" not in row)
        assert row["seconds"] > 0 and row["cpu_seconds"] > 0
        assert sum(row["steps"].values()) <= row["seconds"] * 1.05


@needs_adapter
def test_the_gpu_bench_reports_each_row_as_it_lands():
    """A run cut off (a lent machine's time ends) keeps the rows it measured."""
    from shiftstack.bench.gpu import GpuBenchConfig, run_gpu_bench

    seen = []
    cfg = GpuBenchConfig(sizes=((24, 16),), frames=(2,), repeats=1, oidn=False,
                         modes=("adaptive", "noshift"))
    res = run_gpu_bench(cfg, "gpu", log=lambda m: None,
                        on_row=lambda r: seen.append([row["mode"] for row in r.rows]))
    assert seen == [["adaptive"], ["adaptive", "noshift"]]
    assert res.seconds > 0


@pytest.mark.parametrize("args,message", [
    (["--gpu-sizes", "1920"], "expected WxH"),
    (["--gpu-frames", "4,x"], "expected integers"),
])
def test_bad_gpu_bench_arguments_exit_2(args, message):
    r = subprocess.run([sys.executable, "-m", "shiftstack", "bench", "--device", "gpu", *args],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and message in r.stderr, r.stderr


@needs_adapter
def test_watch_and_eval_take_the_device(tmp_path):
    from shiftstack.evaluation.config import EvalConfig
    from shiftstack.evaluation.methods import Inputs, run_method

    s = synthetic_stack(k=4, h=20, w=24, seed=9)
    shiftstack.save_stack(s, tmp_path / "stack")
    r = subprocess.run([sys.executable, "-m", "shiftstack", "watch", tmp_path / "stack",
                        "--once", "--device", "gpu"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    out = run_method("adaptive", Inputs(s, s, 2, device="gpu"))
    assert "; on gpu: " in out.note, out.note
    with pytest.raises(ValueError, match="device must be one of"):
        EvalConfig(device="tpu").validate()


@needs_adapter
@pytest.mark.render
@pytest.mark.parametrize("scene,offsets", [("cornell-box", "sobol"), ("staircase2", "hammersley")])
def test_rendered_stacks_of_shipped_scenes_on_the_gpu_equal_the_cpu(tmp_path, scene, offsets):
    """Stacks the synthetic tests did not make: a third-party scene rendered with Mitsuba,
    every mode, on the card and on the CPU."""
    from shiftstack.render import render_stack

    scenes = shipped_scenes()
    if scenes is None or not (scenes / scene / "scene.xml").is_file():
        pytest.skip(f"scenes/{scene} not present (set SHIFTSTACK_SCENES)")
    render_stack(str(scenes / scene / "scene.xml"), tmp_path / "s", frames=4, spp=2, width=32,
                 seed=3, offsets=offsets, progress=False, log=lambda m: None)
    s = shiftstack.load_stack(tmp_path / "s")
    assert s.offset_kind == ("sobol" if offsets == "sobol" else "frames")
    _close(shiftstack.denoise(s, device="cpu"), shiftstack.denoise(s, device="gpu"), s)
    for mode in ("shift", "noshift"):
        cpu = shiftstack.denoise(s, mode=mode, radius=3, device="cpu")
        gpu = shiftstack.denoise(s, mode=mode, radius=3, device="gpu")
        for a, b in ((cpu.hdr, gpu.hdr), (cpu.ldr, gpu.ldr)):
            np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6, err_msg=f"{scene}, mode {mode}")


def test_devices_says_what_each_device_would_take():
    r = subprocess.run([sys.executable, "-m", "shiftstack", "devices", "--json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    import json

    info = json.loads(r.stdout)
    assert info["cpu"]["auto"] in info["cpu"]["kernels"]
    assert info["mitsuba_variant"]["variant"] in ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")
    assert info["mitsuba_variant"]["reason"]
    if not any(a["kind"] == "hardware" for a in info["adapters"]):
        assert info["auto"] == "cpu" and info["auto_why"]  # auto never takes a software adapter
    if info["adapters"]:
        assert info["gpu"].startswith("gpu: ") and info["gpu_why"] is None
    else:
        assert info["gpu"] is None and "no GPU adapter" in info["gpu_why"]
    # No Metal on Linux (nor Vulkan on macOS): wgpu then finds no adapter at all.
    env = dict(os.environ, WGPU_BACKEND="vulkan" if sys.platform == "darwin" else "metal")
    r = subprocess.run([sys.executable, "-m", "shiftstack", "devices"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "GPU adapter: none" in r.stdout and "--device auto: cpu (" in r.stdout
    assert "--device gpu:  unavailable (" in r.stdout and "render --variant auto: " in r.stdout
