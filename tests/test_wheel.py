"""The binary wheel: `make wheel` builds it (manylinux, checked), and installed into a fresh
environment with no cargo on PATH it denoises and imports stacks exactly as the development
build does; commands that need an extra that is not installed say which one (exit 2)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import shiftstack
from shiftstack.io.exr import read_channels

from conftest import REPO, synthetic_stack

pytestmark = pytest.mark.slow

MODES = ("adaptive", "shift", "noshift")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    r = subprocess.run(["make", "-C", str(REPO), "wheel", f"DIST={dist}"], capture_output=True,
                       text=True, timeout=1800)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    wheels = list(dist.glob("shiftstack-*.whl"))
    assert len(wheels) == 1 and list(dist.glob("shiftstack-*.tar.gz"))
    return wheels[0]


@pytest.fixture(scope="module")
def fresh(wheel, tmp_path_factory) -> dict[str, str]:
    """A new virtual environment with only the wheel (and its dependencies) installed, and an
    environment whose PATH holds nothing but that environment's commands."""
    env_dir = tmp_path_factory.mktemp("fresh") / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(env_dir)], check=True, timeout=300)
    r = subprocess.run([str(env_dir / "bin" / "python"), "-m", "pip", "install", "--quiet",
                        str(wheel)], capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-2000:]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHON"))}
    env["PATH"] = str(env_dir / "bin")
    env.pop("SHIFTSTACK_BPY_PYTHON", None)
    assert shutil.which("cargo", path=env["PATH"]) is None
    return env


def test_the_wheel_is_manylinux_and_holds_the_compiled_core(wheel):
    assert "abi3" in wheel.name and "manylinux_2_17_x86_64" in wheel.name
    names = zipfile.ZipFile(wheel).namelist()
    assert "shiftstack/_core.abi3.so" in names and "shiftstack/py.typed" in names
    assert "shiftstack/viewer/static/index.html" in names
    assert not [n for n in names if n.startswith(("tests/", "scenes/", "tools/"))]
    audit = shutil.which("auditwheel", path=str(Path(sys.executable).parent))
    if audit is None:
        pytest.skip("auditwheel is not installed")
    r = subprocess.run([audit, "show", str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and '"manylinux_2_17_x86_64"' in " ".join(r.stdout.split())


def _run(env: dict[str, str], *args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run(["shiftstack", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=600, cwd=REPO)


def _rgb(path: Path) -> np.ndarray:
    ch = read_channels(path)
    return np.stack([ch[c] for c in "RGB"], -1)


def test_the_installed_wheel_denoises_as_the_development_build(fresh, tmp_path):
    d = tmp_path / "stack"
    shiftstack.save_stack(synthetic_stack(k=4, h=40, w=33, seed=21), d)
    r = _run(fresh, "info", d)
    assert r.returncode == 0 and "33x40, 4 of 4 frames" in r.stdout, r.stderr
    for mode in MODES:
        got, want = tmp_path / f"{mode}-wheel.exr", tmp_path / f"{mode}-dev.exr"
        r = _run(fresh, "denoise", d, "--mode", mode, "--out", got, "--png",
                 tmp_path / f"{mode}.png", "--no-progress")
        assert r.returncode == 0, r.stderr
        dev = subprocess.run([sys.executable, "-m", "shiftstack", "denoise", str(d), "--mode",
                              mode, "--out", str(want), "--no-progress"], capture_output=True,
                             text=True, timeout=600)
        assert dev.returncode == 0, dev.stderr
        np.testing.assert_array_equal(_rgb(got), _rgb(want))


def test_the_installed_wheel_imports_frames(fresh, tmp_path):
    d = tmp_path / "stack"
    s = synthetic_stack(k=3, h=12, w=10, seed=22)
    shiftstack.save_stack(s, d)
    out = tmp_path / "imported"
    r = _run(fresh, "import", *sorted(d.glob("frame_*.exr")), "--out", out, "--offsets",
             "hammersley")
    assert r.returncode == 0, r.stderr
    got = shiftstack.load_stack(out)
    for name in ("color", "albedo", "normal", "depth", "offsets"):
        np.testing.assert_array_equal(getattr(got, name), getattr(s, name))


@pytest.mark.parametrize("args, extra", [
    (("render", "grille", "--out", "{tmp}/r", "--no-progress"), "render"),
    (("denoise", "{stack}", "--out", "{tmp}/o.exr", "--cluster", "local:1"), "cluster"),
    (("eval", "cornell", "--out", "{tmp}/e", "--no-progress"), "eval"),
])
def test_a_missing_extra_is_named(fresh, tmp_path, args, extra):
    d = tmp_path / "stack"
    shiftstack.save_stack(synthetic_stack(k=2, h=8, w=8), d)
    r = _run(fresh, *(a.format(tmp=tmp_path, stack=d) for a in args))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert f"pip install 'shiftstack[{extra}]'" in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.count("\n") == 1
