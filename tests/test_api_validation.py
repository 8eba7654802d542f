"""Bad input to the Python API raises ValueError naming the problem; nothing panics."""

from __future__ import annotations

import numpy as np
import pytest

import shiftstack

from conftest import synthetic_stack


def _arrays(k=2, h=3, w=4):
    c = np.zeros((k, h, w, 3), np.float32)
    return c, c.copy(), c.copy(), np.ones((k, h, w), np.float32), np.zeros((k, 2))


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda a: a.__setitem__(0, a[0].astype(np.float64)), "color must be float32"),
        (lambda a: a.__setitem__(1, a[1][..., :2]), "albedo must have shape"),
        (lambda a: a.__setitem__(2, a[2][:, :2]), "normal has shape"),
        (lambda a: a.__setitem__(3, a[3][:1]), "depth has shape"),
        (lambda a: a.__setitem__(3, a[3].astype(np.int32)), "depth must be float32"),
        (lambda a: a.__setitem__(4, np.zeros((3, 2))), "offsets must have shape"),
        (lambda a: a.__setitem__(4, np.array([[0, np.nan], [0, 0]])), "offset of frame 0"),
        (lambda a: a.__setitem__(4, np.array([["a", "b"], ["c", "d"]])), "offsets must be numbers"),
        (lambda a: a.__setitem__(0, a[0][0]), "color must have shape"),
    ],
)
def test_stack_rejects(mutate, message):
    args = list(_arrays())
    mutate(args)
    with pytest.raises(ValueError, match=message):
        shiftstack.Stack(*args)


def test_stack_rejects_zero_frames_and_empty_frames():
    with pytest.raises(ValueError, match="at least one frame"):
        shiftstack.Stack(*_arrays(k=0))
    with pytest.raises(ValueError, match="must not be empty"):
        shiftstack.Stack(*_arrays(h=0))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"radius": -1}, "radius must be >= 0"),
        ({"radius": 1.5}, "radius must be an integer"),
        ({"radius": 101}, "radius"),
        ({"sigma": 0}, "sigma must be a finite number > 0"),
        ({"k_tex": -1}, "k_tex"),
        ({"k_col": float("nan")}, "k_col"),
        ({"z_max": float("inf")}, "z_max"),
        ({"n_max": "x"}, "n_max must be a number"),
        ({"k_s": 0}, "k_s"),
        ({"mode": "fast"}, "mode must be one of"),
        ({"tonemap": "filmic"}, "tonemap must be one of"),
        ({"color_space": "ldr"}, "color_space must be one of"),
        ({"exposure": 0}, "exposure"),
        ({"threads": -2}, "threads must be >= 0"),
        ({"keep_frames": "no"}, "keep_frames must be True or False"),
    ],
)
def test_denoise_rejects(kwargs, message):
    with pytest.raises(ValueError, match=message):
        shiftstack.denoise(synthetic_stack(k=2, h=4, w=4), **{"mode": "shift", **kwargs})


def test_denoise_rejects_non_stack():
    with pytest.raises(ValueError, match="shiftstack.Stack"):
        shiftstack.denoise(np.zeros((1, 2, 2, 3), np.float32), mode="shift")


@pytest.mark.parametrize("k", [0, -3, 1.5, True])
def test_hammersley_rejects(k):
    with pytest.raises(ValueError):
        shiftstack.hammersley(k)


def test_result_fields():
    s = synthetic_stack(k=3, h=5, w=6)
    r = shiftstack.denoise(s, mode="shift")
    assert r.ldr.shape == r.hdr.shape == (5, 6, 3)
    assert r.ldr.dtype == r.hdr.dtype == np.float32
    assert r.frames.shape == (3, 5, 6, 3) and r.frames.dtype == np.float32
    assert isinstance(r.nonfinite, int)
    assert shiftstack.denoise(s, mode="noshift").frames is None
