"""Variant selection (no Mitsuba needed)."""

from __future__ import annotations

import pytest

from shiftstack.errors import DependencyError
from shiftstack.render.mitsuba import variant


def test_scalar_when_requested(monkeypatch):
    assert variant.choose_variant("scalar_rgb").variant == "scalar_rgb"


def test_auto_falls_back_to_scalar_without_llvm(monkeypatch):
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(variant, "find_llvm", lambda: None)
    c = variant.choose_variant("auto")
    assert c.variant == "scalar_rgb" and "no LLVM" in c.reason
    with pytest.raises(DependencyError, match="libllvm19"):
        variant.choose_variant("llvm_ad_rgb")


def test_auto_uses_llvm_where_found(monkeypatch, tmp_path):
    lib = tmp_path / "libLLVM.so.19.1"
    lib.write_bytes(b"")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(lib))
    c = variant.choose_variant("auto")
    assert c.variant == "llvm_ad_rgb" and c.llvm_path == str(lib)


def test_old_llvm_versions_are_not_picked(monkeypatch, tmp_path):
    for name in ("libLLVM-15.so.1", "libLLVM.so.16.0", "libLLVM-19.so.1", "libLLVM.so.20.1"):
        (tmp_path / name).write_bytes(b"")
    monkeypatch.setattr(variant, "_LLVM_GLOBS", (str(tmp_path / "libLLVM*"),))
    assert variant.find_llvm().endswith("libLLVM.so.20.1")
    (tmp_path / "libLLVM-19.so.1").unlink()
    (tmp_path / "libLLVM.so.20.1").unlink()
    assert variant.find_llvm() is None


def test_unknown_variant():
    with pytest.raises(ValueError, match="unknown variant"):
        variant.choose_variant("optix_rgb")


def test_auto_takes_the_gpu_where_the_driver_reports_one(monkeypatch):
    monkeypatch.setattr(variant, "cuda_devices", lambda: (2, "2 CUDA devices"))
    c = variant.choose_variant("auto")
    assert c.variant == "cuda_ad_rgb" and "2 CUDA devices" in c.reason
    assert variant.choose_variant("cuda_ad_rgb").variant == "cuda_ad_rgb"
    assert variant.choose_variant("scalar_rgb").variant == "scalar_rgb"
    # With a render thread count (reproducible renders) `auto` stays on the CPU.
    assert variant.choose_variant("auto", gpu=False).variant in ("llvm_ad_rgb", "scalar_rgb")


def test_without_a_gpu_auto_takes_the_cpu_and_cuda_is_refused(monkeypatch):
    monkeypatch.setattr(variant, "cuda_devices", lambda: (0, "no NVIDIA driver (libcuda.so.1)"))
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(variant, "find_llvm", lambda: None)
    assert variant.choose_variant("auto").variant == "scalar_rgb"
    with pytest.raises(DependencyError, match="needs an NVIDIA GPU: no NVIDIA driver"):
        variant.choose_variant("cuda_ad_rgb")


def test_the_driver_probe_answers_on_any_machine():
    n, why = variant.cuda_devices()
    if n:
        assert why == f"{n} CUDA device{'s' if n > 1 else ''}"
    else:
        assert why.startswith(("no NVIDIA driver", "the NVIDIA driver")), why
