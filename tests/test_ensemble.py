"""Mode ensemble: the core's arithmetic against the plain reference, the members, the API
and the command line (docs/ensemble.md)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import reference_ensemble as ref
import shiftstack
from shiftstack import _core
from shiftstack.core import members as members_mod
from shiftstack.core.ensemble import ENSEMBLE_DEFAULTS, validate_ensemble_params
from shiftstack.io.exr import read_channels

from conftest import synthetic_stack

SOLVE = {"sigma": 1.5, "ridge": 1e-3}


def _inputs(seed, n=3, h=7, w=9):
    """Members that are the truth plus noise of different sizes."""
    rng = np.random.default_rng(seed)
    truth = (0.2 + rng.random((h, w, 3))).astype(np.float32)
    noise = [0.02, 0.1, 0.3, 0.05][:n]
    half = lambda: np.stack([truth + s * rng.standard_normal(truth.shape) for s in noise])  # noqa: E731
    a, b, d = (half().astype(np.float32) for _ in range(3))
    ya, yb = ((truth + 0.2 * rng.standard_normal(truth.shape)).astype(np.float32) for _ in range(2))
    return [np.ascontiguousarray(x, np.float32) for x in (a, b, d, ya, yb)]


@pytest.mark.parametrize("seed", range(4))
def test_the_core_equals_the_reference(seed):
    args = _inputs(seed, n=3 + seed % 2)
    image, weights = _core.ensemble(*args, **SOLVE)
    want_image, want_w, hms, fs = ref.ensemble(*args, **SOLVE)
    assert weights.dtype == np.float32 and weights.shape == want_w.shape
    # on the simplex
    assert (weights >= 0).all()
    np.testing.assert_allclose(weights.sum(-1), 1.0, atol=1e-6)
    # the reference's optimum: same objective, and the same weights where it is well posed
    h, w = weights.shape[:2]
    for y in range(h):
        for x in range(w):
            got = ref.objective(hms[y, x], fs[y, x], weights[y, x].astype(np.float64))
            best = ref.objective(hms[y, x], fs[y, x], want_w[y, x])
            assert got <= best + 1e-6 * (1 + abs(best)), (y, x)
    np.testing.assert_allclose(weights, want_w, atol=2e-3)
    np.testing.assert_allclose(image, want_image, rtol=1e-4, atol=1e-5)


def test_blend_is_the_weighted_sum_with_negative_values_as_zero():
    a, _, d, *_ = _inputs(9)
    d[1, 0, 0] = -5.0
    rng = np.random.default_rng(1)
    w = rng.random(d.shape[1:3] + (d.shape[0],)).astype(np.float32)
    w /= w.sum(-1, keepdims=True)
    np.testing.assert_allclose(_core.ensemble_blend(d, w), ref.blend(d, w), rtol=1e-6, atol=1e-6)


def test_the_exact_member_wins():
    """Where one member is the halves' expectation and the others are off, it takes the weight."""
    rng = np.random.default_rng(4)
    h, w = 10, 12
    truth = (0.3 + rng.random((h, w, 3))).astype(np.float32)
    off = np.stack([truth * 1.3, truth, truth * 1.6 + 0.05])  # no blend of the others is it
    ya, yb = ((truth + 0.05 * rng.standard_normal(truth.shape)).astype(np.float32) for _ in range(2))
    args = [np.ascontiguousarray(x, np.float32) for x in (off, off, off, ya, yb)]
    _, weights = _core.ensemble(*args, **{**SOLVE, "sigma": 3.0})
    assert weights[..., 1].min() > 0.9


def test_bad_arrays_are_refused():
    args = _inputs(0)
    with pytest.raises(ValueError, match="half_b"):
        _core.ensemble(args[0], args[1][:, :-1].copy(), *args[2:], **SOLVE)
    bad = [x.copy() for x in args]
    bad[3][0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        _core.ensemble(*bad, **SOLVE)
    with pytest.raises(ValueError, match="ensemble_sigma"):
        _core.ensemble(*args, **{**SOLVE, "sigma": 0.1})
    with pytest.raises(ValueError, match="weights"):
        _core.ensemble_blend(args[2], np.zeros((7, 9, 2), np.float32))


def test_parameters_are_validated():
    assert validate_ensemble_params() == dict(ENSEMBLE_DEFAULTS)
    for bad in ({"ensemble_sigma": 0.1}, {"ensemble_sigma": 99}, {"ensemble_sigma": "x"},
                {"ensemble_sigma": float("nan")}, {"ensemble_ridge": -1},
                {"ensemble_radius": 1}):
        with pytest.raises(ValueError):
            validate_ensemble_params(**bad)


def test_one_member_is_that_member():
    s = synthetic_stack(k=8, h=10, w=12, seed=3)
    r = shiftstack.denoise(s, mode="ensemble", members=["average"])
    assert r.members == ("average",) and r.weights.shape == (10, 12, 1)
    np.testing.assert_array_equal(r.weights, 1.0)
    np.testing.assert_allclose(r.hdr, np.maximum(s.average(), 0), rtol=1e-6)


def test_mode_ensemble_through_denoise():
    s = synthetic_stack(k=8, h=12, w=14, seed=5)
    r = shiftstack.denoise(s, mode="ensemble", members=["average", "adaptive", "nfor"])
    assert r.members == ("average", "adaptive", "nfor")
    assert r.weights.shape == (12, 14, 3) and (r.weights >= 0).all()
    np.testing.assert_allclose(r.weights.sum(-1), 1.0, atol=1e-6)
    assert set(r.member_seconds) == {"average", "adaptive", "nfor", "weights"}
    assert r.error is not None and r.error.relative.shape == (12, 14, 3)
    assert r.ldr.shape == (12, 14, 3) and 0 <= r.ldr.min() and r.ldr.max() <= 1
    # the result is the core's blend of the whole stack's members
    whole = np.stack([members_mod.run_member(m, s, members_mod.Settings()) for m in r.members])
    np.testing.assert_allclose(r.hdr, _core.ensemble_blend(whole, r.weights), rtol=1e-6)
    # any thread count, the same bits
    r1 = shiftstack.denoise(s, mode="ensemble", members=["average", "adaptive"], threads=1)
    r2 = shiftstack.denoise(s, mode="ensemble", members=["average", "adaptive"], threads=2)
    np.testing.assert_array_equal(r1.hdr, r2.hdr)
    np.testing.assert_array_equal(r1.weights, r2.weights)


def test_a_member_that_cannot_run_is_left_out_and_named(monkeypatch):
    monkeypatch.setattr(members_mod, "oidn_available", lambda: (False, "pyoidn is not installed"))
    s = synthetic_stack(k=4, h=8, w=9, seed=2)
    r = shiftstack.denoise(s, mode="ensemble", members=["average", "oidn"])
    assert r.members == ("average",) and r.skipped == ("oidn: pyoidn is not installed",)
    with pytest.raises(ValueError, match="no member could run"):
        shiftstack.denoise(s, mode="ensemble", members=["oidn"])


@pytest.mark.parametrize("k, message", [(3, "even number of frames"), (2, "at least 4"),
                                        (6, None)])
def test_frame_counts(k, message):
    s = synthetic_stack(k=k, h=6, w=7, seed=k)
    if message is None:
        # halves of three frames: NFOR cannot split them, the rest runs
        r = shiftstack.denoise(s, mode="ensemble", members=["average", "nfor"])
        assert r.members == ("average",) and r.skipped[0].startswith("nfor: ")
        return
    with pytest.raises(ValueError, match=message):
        shiftstack.denoise(s, mode="ensemble")


def test_unknown_members_and_misplaced_options_are_refused():
    s = synthetic_stack(k=4, h=6, w=7)
    with pytest.raises(ValueError, match="unknown ensemble member"):
        shiftstack.denoise(s, mode="ensemble", members=["average", "bm3d"])
    with pytest.raises(ValueError, match="mode ensemble's"):
        shiftstack.denoise(s, mode="adaptive", members=["average"])


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "shiftstack", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_cli_writes_the_result_weights_and_error(tmp_path):
    s = synthetic_stack(k=8, h=10, w=12, seed=8)
    shiftstack.save_stack(s, tmp_path / "stack")
    out, wts, err = tmp_path / "e.exr", tmp_path / "w.exr", tmp_path / "err.exr"
    r = _cli("denoise", tmp_path / "stack", "--mode", "ensemble", "--members", "average,adaptive",
             "--out", out, "--png", tmp_path / "e.png", "--weights-out", wts, "--error-out", err,
             "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "mode ensemble, members average" in r.stdout and "estimated relMSE" in r.stdout
    want = shiftstack.denoise(shiftstack.load_stack(tmp_path / "stack"), mode="ensemble",
                              members=["average", "adaptive"])
    ch = read_channels(out)
    np.testing.assert_array_equal(np.stack([ch["R"], ch["G"], ch["B"]], -1), want.hdr)
    w = read_channels(wts)
    assert set(w) == {"average", "adaptive", "chosen"}
    np.testing.assert_array_equal(w["adaptive"], want.weights[..., 1])
    np.testing.assert_array_equal(w["chosen"], np.argmax(want.weights, -1))
    e = read_channels(err)
    np.testing.assert_array_equal(e["G"], want.error.relative[..., 1])


@pytest.mark.parametrize("args, message", [
    (["--members", "average,bm3d"], "unknown ensemble member"),
    (["--ensemble-sigma", "0"], "expected a finite number > 0"),
    (["--ensemble-sigma", "30"], "ensemble_sigma must be"),
    (["--cluster", "local:1", "--device", "gpu"], "workers' CPUs"),
])
def test_cli_bad_ensemble_input_exits_2_and_keeps_outputs(tmp_path, args, message):
    s = synthetic_stack(k=4, h=6, w=7, seed=1)
    shiftstack.save_stack(s, tmp_path / "stack")
    out = tmp_path / "e.exr"
    out.write_bytes(b"keep")
    r = _cli("denoise", tmp_path / "stack", "--mode", "ensemble", "--out", out, *args)
    assert r.returncode == 2 and message in r.stderr.strip().splitlines()[-1], r.stderr
    assert out.read_bytes() == b"keep"


def test_cli_odd_frames_and_options_outside_the_mode_exit_2(tmp_path):
    s = synthetic_stack(k=5, h=6, w=7, seed=1)
    shiftstack.save_stack(s, tmp_path / "stack")
    r = _cli("denoise", tmp_path / "stack", "--mode", "ensemble", "--out", tmp_path / "e.exr")
    assert r.returncode == 2 and "even number of frames" in r.stderr
    assert not (tmp_path / "e.exr").exists()
    r = _cli("denoise", tmp_path / "stack", "--weights-out", tmp_path / "w.exr",
             "--out", tmp_path / "e.exr")
    assert r.returncode == 2 and "mode ensemble's" in r.stderr


def test_nfor_on_odd_halves_is_refused_before_any_run(monkeypatch):
    calls = []
    real = members_mod.nfor
    monkeypatch.setattr(members_mod, "nfor", lambda s, **kw: calls.append(s.frames) or real(s, **kw))
    s = synthetic_stack(k=6, h=6, w=7, seed=6)
    r = shiftstack.denoise(s, mode="ensemble", members=["average", "nfor"])
    assert r.members == ("average",) and calls == []


def test_cached_runs_count_in_the_seconds():
    """The evaluation shares member runs through the cache: their recorded seconds count."""
    from shiftstack.core.ensemble import ensemble

    s = synthetic_stack(k=4, h=6, w=7, seed=7)
    cache = {}
    first = ensemble(s, members=["average", "adaptive"], cache=cache)
    assert set(cache) == {(m, i) for m in ("average", "adaptive") for i in range(3)}
    cache = {k: (img, 100.0) for k, (img, _) in cache.items()}
    again = ensemble(s, members=["average", "adaptive"], cache=cache)
    np.testing.assert_array_equal(again.hdr, first.hdr)
    assert again.member_seconds["average"] == again.member_seconds["adaptive"] == 300.0
    assert again.seconds >= 600.0


def test_cli_ensemble_sigma_outside_the_mode_exits_2(tmp_path):
    s = synthetic_stack(k=4, h=6, w=7, seed=1)
    shiftstack.save_stack(s, tmp_path / "stack")
    r = _cli("denoise", tmp_path / "stack", "--ensemble-sigma", "4", "--out", tmp_path / "e.exr")
    assert r.returncode == 2 and "--ensemble-sigma" in r.stderr
